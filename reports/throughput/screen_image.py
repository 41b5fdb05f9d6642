"""Screen image settings for the CPU image preset (conf/image.yaml), on a quiet machine.

Usage (from the repository root):
  python reports/throughput/screen_image.py reports/throughput/image.jsonl [CANDIDATES_JSON]
      [--store data/labeled/transfer_cube-uniform.zarr --steps 600]

A candidate changes conf/image.yaml's image settings; every key is optional:
  {"hw": [60, 80], "cameras": ["top"], "widths": [32, 64, 128, 256], "norm": "group",
   "augment": "shift", "shift_pad": 4, "crop_fraction": 0.9, "image_encoder": "shared",
   "batch": 32}
Without CANDIDATES_JSON, DEFAULT_CANDIDATES below: the preset, then one setting changed at a
time. For each candidate, in fresh processes (`hactvq bench`'s cells, so the figures are the
bench's): ACT's and GC-ACT's training samples/s, HACT-Vq's ms per control step (its TO samples
and image-encoder passes included) and whether issue 12's targets are met (<= 20 ms, >= 100
samples/s), and the high level's training samples/s (on stored features, or on images with
its own ResNet). With --store, an image store of the candidate's resolution and cameras, a
short GC-ACT training gives the loss on the whole validation split (as screen_recipes.py);
candidates of another resolution skip it. A validation loss does not choose a recipe by
itself (README.md: "a lower validation loss is not a better policy"): the closed loop does.
Rows are appended to the output file, one JSON object per line.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from hactvq.bench import _synthetic_store, run_cell, train_rate
from hactvq.config import Params, compose_profile, validate

DEFAULT_CANDIDATES: list[dict[str, Any]] = [
    {},  # conf/image.yaml as it is
    {"hw": [64, 80]},
    {"hw": [96, 128]},
    {"hw": [120, 160]},
    {"widths": [32, 64, 128, 256]},  # the first preset's (reports/throughput/README.md)
    {"widths": [64, 128, 256, 512]},
    {"norm": "batch"},
    {"augment": "crop"},
    {"augment": "none"},
    {"image_encoder": "own"},
    {"cameras": ["top", "left_wrist"]},
    # before issue 12: what `hactvq bench` timed at 16 samples/s and 71 ms per step, a
    # torchvision-width ResNet-18 with batch norm at 120x160 for each level
    {"hw": [120, 160], "widths": [64, 128, 256, 512], "norm": "batch", "augment": "none",
     "image_encoder": "own"},
]


def candidate_params(c: dict[str, Any]) -> Params:
    """conf/image.yaml with the candidate's settings."""
    raw = compose_profile("image")
    if "hw" in c:
        raw["sim"].update(image_height=c["hw"][0], image_width=c["hw"][1])
    if "cameras" in c:
        raw["sim"]["cameras"] = c["cameras"]
    backbone, augment = raw["policy"]["backbone"], raw["policy"]["augment"]
    backbone.update({k: c[k] for k in ("widths", "norm") if k in c})
    augment.update({k: c[k] for k in ("shift_pad", "crop_fraction") if k in c})
    if "augment" in c:
        augment["kind"] = c["augment"]
    if "image_encoder" in c:
        raw["high"]["image_encoder"] = c["image_encoder"]
    if "batch" in c:
        raw["train_gcact"]["batch_size"] = c["batch"]
    return validate(raw, source=f"candidate {json.dumps(c)}")


def high_rate(raw: dict[str, Any], steps: int) -> float:
    """The high level's training samples/s on synthetic data (a fresh process runs it)."""
    import torch

    from hactvq.experiment.common import high_reads_image_features, obs_spec
    from hactvq.experiment.train import datasets
    from hactvq.models.policy import build_model

    p = Params.model_validate(raw)
    torch.manual_seed(0)
    torch.set_num_threads(p.experiment.torch_threads)
    store = _synthetic_store(p, n_episodes=4, length=max(2 * p.policy.chunk_size, 120))
    high = build_model(p, "hact_vq", "high", obs_spec(p, store))
    rng, n = np.random.default_rng(0), store.n_frames
    labels = {"h_index": rng.integers(0, p.models.hact_vq.n_subgoal_codes, n),
              "z_index": rng.integers(0, p.models.hact_vq.n_style_codes, n)}  # fmt: skip
    shared = high_reads_image_features(p, "hact_vq")
    if shared:  # what encode_codes would store: the GC-ACT's features of every frame
        n_tokens = high.obs_encoder.images.n_tokens
        labels["image_features"] = rng.normal(size=(n, n_tokens, p.policy.d_model)).astype(
            np.float32)  # fmt: skip
    train_ds, _, _ = datasets(p, store.with_data(labels), p.train_to, 0,
                              ("h_index", "z_index", "time_bin"),
                              "image_features" if shared else None)  # fmt: skip
    return round(train_rate(high, train_ds, p.train_to.batch_size, p.train_to.lr, steps), 1)


def validation_loss(p: Params, store_path: str, steps: int) -> dict[str, Any]:
    """A short GC-ACT training on a real image store: its wall time and whole-split val loss."""
    import torch

    from hactvq.data.stats import compute_stats
    from hactvq.data.store import EpisodeStore
    from hactvq.experiment.common import obs_spec
    from hactvq.experiment.train import datasets
    from hactvq.models.policy import build_model
    from hactvq.training.loop import train
    from hactvq.training.passes import evaluate_loss

    store = EpisodeStore.open(store_path)
    cams = [f"images/{c}" for c in p.sim.cameras]
    hw = (p.sim.image_height, p.sim.image_width)
    if any(c not in store.data or store.data[c].shape[1:3] != hw for c in cams):
        return {"val": f"skipped: {store_path} has no {hw[0]}x{hw[1]} {p.sim.cameras} images"}
    raw = p.model_dump(mode="json")
    raw["train_gcact"].update(steps=steps, val_every=max(50, steps // 4), ckpt_every=steps,
                              log_every=50)  # fmt: skip
    raw["models"]["hact_vq"]["vq"]["revive_until"] = steps // 2
    p = Params.model_validate(raw)
    torch.manual_seed(0)
    low = build_model(p, "hact_vq", "low", obs_spec(p, store))
    tr, va, eps = datasets(p, store, p.train_gcact, 0)
    low.set_normalizer_stats(compute_stats(store.data, store.episode_ends, eps,
                                           keys=tuple(low.normalizer.dims)))  # fmt: skip
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        train(low, tr, va, p.train_gcact, seed=0, ckpt_path=f"{d}/ck.pt", model_path=f"{d}/m.pt",
              device="cpu", threads=p.experiment.torch_threads, progress=False)  # fmt: skip
        wall = time.perf_counter() - t0
    assert va is not None
    full = evaluate_loss(low, va, batch_size=64)
    return {"train_steps": steps, "wall_s": round(wall, 1),
            **{f"val_{k}": round(v, 5) for k, v in full.items()}}  # fmt: skip


def screen(c: dict[str, Any], store: str | None, steps: int) -> dict[str, Any]:
    p = candidate_params(c)
    raw = p.model_dump(mode="json")
    row: dict[str, Any] = {"candidate": c}
    ctx = mp.get_context("spawn")
    for model in ("act", "hact_vq"):
        with ctx.Pool(1) as pool:  # a fresh process per cell, as `hactvq bench`
            cell = pool.apply(run_cell, ((raw, model, 10, 50),))
        row[model] = {k: v for k, v in cell.items() if k != "model"}
    with ctx.Pool(1) as pool:
        row["high_train_samples_per_s"] = pool.apply(high_rate, (raw, 10))
    if store is not None:
        row |= validation_loss(p, store, steps)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out", help="JSONL file the rows are appended to")
    ap.add_argument("candidates", nargs="?", help="a JSON list of candidates")
    ap.add_argument("--store", help="a labeled image store: a short training per candidate")
    ap.add_argument("--steps", type=int, default=600, help="its training steps")
    args = ap.parse_args()
    candidates = json.loads(args.candidates) if args.candidates else DEFAULT_CANDIDATES
    for c in candidates:
        row = screen(c, args.store, args.steps)
        print(json.dumps(row), flush=True)
        with Path(args.out).open("a") as f:
            f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
