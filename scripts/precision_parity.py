"""Issue 25's parity check: does bf16 training reach fp32's validation loss?

Short trainings of the image preset's low levels (conf/image.yaml: ACT and HACT-Vq's GC-ACT)
through the training loop (src/hactvq/training/loop.py) on `hactvq bench`'s synthetic store,
fp32 against bf16 autocast (`train_gcact.precision`), same seed, same batches; fp32 with a
second seed gives the seed-to-seed spread to read the difference against. One JSON line per
run on stdout. Each run takes about a minute on 2 cores.

    python scripts/precision_parity.py [--steps 300] [--models act hact_vq] [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from hactvq.bench import synthetic_store
from hactvq.config import Params, compose_profile, validate
from hactvq.data.stats import compute_stats
from hactvq.experiment.common import obs_spec
from hactvq.experiment.train import datasets
from hactvq.models.policy import build_model
from hactvq.training.device import seed_everything
from hactvq.training.loop import TrainRun, train


def preset(steps: int, precision: str, threads: int = 2) -> Params:
    raw = compose_profile("image")
    raw["experiment"]["torch_threads"] = threads
    raw["train_gcact"].update(
        steps=steps, val_every=steps, log_every=steps, ckpt_every=steps, precision=precision
    )
    return validate(raw)


def run(
    model: str, steps: int, precision: str, seed: int, store: object, threads: int
) -> dict[str, object]:
    p = preset(steps, precision, threads)
    cfg = p.train_gcact
    train_ds, val_ds, train_eps = datasets(p, store, cfg, seed=seed)  # type: ignore[arg-type]
    seed_everything(seed)
    net = build_model(p, model, "low", obs_spec(p, store))  # type: ignore[arg-type]
    net.set_normalizer_stats(
        compute_stats(
            store.data,  # type: ignore[attr-defined]
            store.episode_ends,  # type: ignore[attr-defined]
            train_eps,
            keys=tuple(net.normalizer.dims),
        )
    )
    with tempfile.TemporaryDirectory() as tmp:
        train_run = TrainRun(
            cfg,
            seed,
            Path(tmp) / "r.pt",
            Path(tmp) / "m.pt",
            device="cpu",
            threads=p.experiment.torch_threads,
            progress=False,
        )
        result = train(net, train_ds, val_ds, train_run)
    return {
        "model": model,
        "precision": precision,
        "seed": seed,
        "steps": steps,
        "train_loss": result.train_loss,
        "val_loss": result.val_loss,
        "wall_s": round(result.wall_s, 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--models", nargs="+", default=["act", "hact_vq"])
    ap.add_argument("--threads", type=int, default=2, help="intra-op threads (params: 2)")
    args = ap.parse_args()
    # 10 episodes: the 0.1 validation fraction holds one out
    store = synthetic_store(preset(args.steps, "fp32"), n_episodes=10, length=120)
    for model in args.models:
        rows = [
            run(model, args.steps, prec, seed, store, args.threads)
            for prec, seed in (("fp32", 0), ("bf16", 0), ("fp32", 1))
        ]
        base = rows[0]["val_loss"]
        for row in rows:
            row["val_vs_fp32_seed0"] = round(row["val_loss"] / base - 1, 4)  # type: ignore[operator]
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
