"""Screen training recipes: wall time and full-validation-split loss at the end.

Usage (from the repository root, after `dvc repro` made data/labeled/transfer_cube-uniform.zarr):
  python reports/throughput/screen_recipes.py JSON_LIST_OF_RECIPES reports/throughput/recipes.jsonl
A recipe: {"model", "bs", "lr", "sched", "steps"[, "seed", "dropout"]}; VQ models revive codes
until half the steps. Rows are appended to the output file.
"""
import json
import sys
import tempfile
import time
from pathlib import Path

import torch

from hactvq.config import Params, load_params
from hactvq.data.stats import compute_stats
from hactvq.data.store import EpisodeStore
from hactvq.experiment.common import obs_spec
from hactvq.experiment.train import datasets
from hactvq.models.policy import build_model
from hactvq.training.loop import train
from hactvq.training.passes import evaluate_loss

p0 = load_params("params.yaml")
store = EpisodeStore.open("data/labeled/transfer_cube-uniform.zarr")
obs = obs_spec(p0, store)
recipes = json.loads(sys.argv[1])
out = Path(sys.argv[2])
for r in recipes:
    model, bs, lr, sched, steps = r["model"], r["bs"], r["lr"], r["sched"], r["steps"]
    seed = r.get("seed", 0)
    raw = p0.model_dump(mode="json")
    raw["train_gcact"].update(batch_size=bs, lr=lr, lr_schedule=sched, steps=steps,
                              val_every=max(50, steps // 8), ckpt_every=steps, log_every=50)
    if "dropout" in r:
        raw["policy"]["dropout"] = r["dropout"]
    if model in ("hact_vq", "act_vq"):
        raw["models"][model]["vq"]["revive_until"] = steps // 2
    p = Params.model_validate(raw)
    torch.manual_seed(seed)
    low = build_model(p, model, "low", obs)
    tr, va, eps = datasets(p, store, p.train_gcact, seed)
    keys = tuple(low.normalizer.dims)
    low.set_normalizer_stats(compute_stats(store.data, store.episode_ends, eps, keys=keys))
    d = tempfile.mkdtemp()
    t0 = time.perf_counter()
    res = train(low, tr, va, p.train_gcact, seed=seed, ckpt_path=f"{d}/ck.pt",
                model_path=f"{d}/m.pt", device="cpu", threads=2, progress=False)
    wall = time.perf_counter() - t0
    full = evaluate_loss(low, va, batch_size=256)
    row = {**r, "wall_s": round(wall, 1), **{f"val_{k}": round(v, 5) for k, v in full.items()}}
    print(json.dumps(row), flush=True)
    with out.open("a") as f:
        f.write(json.dumps(row) + "\n")
