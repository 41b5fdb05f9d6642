"""`hactvq bench screen-image` and `hactvq bench screen-recipes`: the screens that chose the
training recipe and the CPU image preset (reports/throughput/README.md).

Both append one JSON object per candidate to an output file (``recipes.jsonl``,
``image.jsonl`` in reports/throughput/) and print it. A validation loss does not choose a
recipe by itself (the README: "a lower validation loss is not a better policy"): the closed
loop does (scripts/closed_loop_image.sh, scripts/probe_image.py).

**screen-recipes** trains the low level of a model on a labeled store (``dvc repro`` makes
data/labeled/transfer_cube-uniform.zarr) for each recipe and gives the whole training's wall
time and the loss on the whole validation split. A recipe::

    {"model": "act", "bs": 32, "lr": 1e-3, "sched": "cosine", "steps": 1800
     [, "seed": 0, "dropout": 0.1]}

on the params file's other settings; VQ models revive codes until half the steps.

**screen-image** times conf/image.yaml with changes (a candidate; every key optional)::

    {"hw": [60, 80], "cameras": ["top"], "widths": [32, 64, 128, 256], "norm": "group",
     "augment": "shift", "shift_pad": 4, "crop_fraction": 0.9, "image_encoder": "shared",
     "batch": 32}

Without candidates, ``DEFAULT_CANDIDATES``: the preset, then one setting changed at a time.
For each candidate, in fresh processes (`hactvq bench`'s cells, so the figures are the
bench's): ACT's and GC-ACT's training samples/s, HACT-Vq's ms per control step (its TO samples
and image-encoder passes included) and whether issue 12's targets are met (<= 20 ms, >= 100
samples/s), and the high level's training samples/s (on stored features, or on images with
its own ResNet). With ``--store``, an image store of the candidate's resolution and cameras, a
short GC-ACT training gives the loss on the whole validation split, as screen-recipes does;
candidates of another resolution skip it.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import tempfile
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from hactvq.bench import run_cell, synthetic_store, train_rate
from hactvq.config import Params, compose_profile, load_params, validate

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
    {
        "hw": [120, 160],
        "widths": [64, 128, 256, 512],
        "norm": "batch",
        "augment": "none",
        "image_encoder": "own",
    },
]


def append_row(out: str | Path, row: dict[str, Any]) -> None:
    """Print `row` and append it to the JSONL file `out`."""
    print(json.dumps(row), flush=True)
    with Path(out).open("a") as f:
        f.write(json.dumps(row) + "\n")


def short_training(p: Params, model: str, store: Any, seed: int, eval_batch: int) -> dict[str, Any]:
    """`model`'s low level trained on `store` with `p.train_gcact`: the training's wall time
    (validation passes included) and the losses over the whole validation split."""
    import torch

    from hactvq.data.stats import compute_stats
    from hactvq.experiment.common import obs_spec
    from hactvq.experiment.train import datasets
    from hactvq.models.networks import build_model
    from hactvq.training.loop import TrainRun, train
    from hactvq.training.passes import evaluate_loss

    torch.manual_seed(seed)
    low = build_model(p, model, "low", obs_spec(p, store))
    tr, va, eps = datasets(p, store, p.train_gcact, seed)
    low.set_normalizer_stats(
        compute_stats(store.data, store.episode_ends, eps, keys=tuple(low.normalizer.dims))
    )
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        run = TrainRun(
            p.train_gcact,
            seed,
            Path(d) / "ck.pt",
            Path(d) / "m.pt",
            device="cpu",
            threads=p.experiment.torch_threads,
            progress=False,
        )
        train(low, tr, va, run)
        wall = time.perf_counter() - t0
    assert va is not None
    full = evaluate_loss(low, va, batch_size=eval_batch)
    return {"wall_s": round(wall, 1), **{f"val_{k}": round(v, 5) for k, v in full.items()}}


# ---------------------------------------------------------------------------- recipes


def recipe_params(p0: Params, r: dict[str, Any]) -> Params:
    """`p0` with the recipe `r`'s low-level training."""
    steps = r["steps"]
    raw = p0.model_dump(mode="json")
    raw["train_gcact"].update(
        batch_size=r["bs"],
        lr=r["lr"],
        lr_schedule=r["sched"],
        steps=steps,
        val_every=max(50, steps // 8),
        ckpt_every=steps,
        log_every=50,
    )
    if "dropout" in r:
        raw["policy"]["dropout"] = r["dropout"]
    if r["model"] in ("hact_vq", "act_vq"):
        raw["models"][r["model"]]["vq"]["revive_until"] = steps // 2
    return Params.model_validate(raw)


def screen_recipes(
    recipes: Iterable[dict[str, Any]],
    out: str | Path,
    params: str | Path = "params.yaml",
    store_path: str | Path = "data/labeled/transfer_cube-uniform.zarr",
) -> list[dict[str, Any]]:
    """Every recipe's row (the recipe, `wall_s`, `val_*`), each appended to `out` when done."""
    from hactvq.data.store import EpisodeStore

    p0 = load_params(params)
    store = EpisodeStore.open(store_path)
    rows = []
    for r in recipes:
        p = recipe_params(p0, r)
        row = {**r, **short_training(p, r["model"], store, r.get("seed", 0), eval_batch=256)}
        append_row(out, row)
        rows.append(row)
    return rows


# ---------------------------------------------------------------------------- images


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
    from hactvq.models.networks import build_model

    p = Params.model_validate(raw)
    torch.manual_seed(0)
    torch.set_num_threads(p.experiment.torch_threads)
    store = synthetic_store(p, n_episodes=4, length=max(2 * p.policy.chunk_size, 120))
    high = build_model(p, "hact_vq", "high", obs_spec(p, store))
    rng, n = np.random.default_rng(0), store.n_frames
    labels = {
        "h_index": rng.integers(0, p.models.hact_vq.n_subgoal_codes, n),
        "z_index": rng.integers(0, p.models.hact_vq.n_style_codes, n),
    }
    shared = high_reads_image_features(p, "hact_vq")
    if shared:  # what encode_codes would store: the GC-ACT's features of every frame
        n_tokens = high.obs_encoder.images.n_tokens
        labels["image_features"] = rng.normal(size=(n, n_tokens, p.policy.d_model)).astype(
            np.float32
        )
    train_ds, _, _ = datasets(
        p,
        store.with_data(labels),
        p.train_to,
        0,
        ("h_index", "z_index", "time_bin"),
        "image_features" if shared else None,
    )
    return round(train_rate(high, train_ds, p.train_to.batch_size, p.train_to.lr, steps), 1)


def image_validation_loss(p: Params, store_path: str | Path, steps: int) -> dict[str, Any]:
    """A short GC-ACT training on a real image store: its wall time and whole-split val loss
    (`val` says why when the store's images are not the candidate's)."""
    from hactvq.data.store import EpisodeStore

    store = EpisodeStore.open(store_path)
    cams = [f"images/{c}" for c in p.sim.cameras]
    hw = (p.sim.image_height, p.sim.image_width)
    if any(c not in store.data or store.data[c].shape[1:3] != hw for c in cams):
        return {"val": f"skipped: {store_path} has no {hw[0]}x{hw[1]} {p.sim.cameras} images"}
    raw = p.model_dump(mode="json")
    raw["train_gcact"].update(
        steps=steps, val_every=max(50, steps // 4), ckpt_every=steps, log_every=50
    )
    raw["models"]["hact_vq"]["vq"]["revive_until"] = steps // 2
    p = Params.model_validate(raw)
    return {"train_steps": steps, **short_training(p, "hact_vq", store, 0, eval_batch=64)}


def screen_candidate(
    c: dict[str, Any], store: str | Path | None = None, steps: int = 600
) -> dict[str, Any]:
    """One candidate's row: `hactvq bench`'s ACT and HACT-Vq cells, the high level's rate and,
    with `store`, a short training's validation loss."""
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
        row |= image_validation_loss(p, store, steps)
    return row


def screen_image(
    out: str | Path,
    candidates: Iterable[dict[str, Any]] | None = None,
    store: str | Path | None = None,
    steps: int = 600,
) -> list[dict[str, Any]]:
    """Every candidate's row (default `DEFAULT_CANDIDATES`), each appended to `out` when done."""
    rows = []
    for c in DEFAULT_CANDIDATES if candidates is None else candidates:
        row = screen_candidate(c, store, steps)
        append_row(out, row)
        rows.append(row)
    return rows
