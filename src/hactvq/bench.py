"""`hactvq bench`: training throughput, peak memory and control latency of every model.

"train s/model" is the low level's whole training (`train_gcact.steps` x `batch_size`
samples) at the measured rate, without validation passes or checkpoints; the stage's own
wall time is in `reports/runtime/train_gcact/`.

The params' own observations and, for state params, the same params in image mode with one
120x160 camera; image params (`--preset image`, conf/image.yaml) are timed as they are. Each
(model, obs) cell runs in a fresh process so that its peak resident memory is its own.
Inference is timed per control step with a query at every step (the worst case: no open-loop
chunk execution), HACT-Vq's N TO samples and its one image-encoder pass included (with
`high.image_encoder: shared` both levels read the GC-ACT's image features).

With image observations the HACT-Vq row carries issue 12's targets on 2 cores: at most 20 ms
per control step (50 Hz real time, ACT's own budget) and at least 100 GC-ACT training samples
per second; the table shows each beside its figure, met or not. They are figures to read, not
assertions: timings depend on the machine and its load.
"""

from __future__ import annotations

import multiprocessing as mp
import resource
import time
from typing import Any

import numpy as np

from hactvq.config import Params, compose_profile, load_params, validate
from hactvq.registry import MODELS

# issue 12's targets for image observations on 2 cores: (metric, "max" | "min", value)
IMAGE_TARGETS = {
    "hact_vq": (("infer_ms_per_step", "max", 20.0), ("train_samples_per_s", "min", 100.0)),
}


def _synthetic_store(p: Params, n_episodes: int, length: int) -> Any:
    from hactvq.data.labels import label_store
    from hactvq.data.store import EpisodeStore

    rng = np.random.default_rng(0)
    eps = []
    for _ in range(n_episodes):
        t = np.linspace(0, 1, length, dtype=np.float32)[:, None]
        ep = {
            "qpos": np.sin(t * rng.uniform(1, 5, 14)).astype(np.float32),
            "qvel": np.zeros((length, 14), np.float32),
            "action": np.cos(t * rng.uniform(1, 5, 14)).astype(np.float32),
            "env_state": rng.normal(size=(length, 7)).astype(np.float32),
        }
        if p.sim.obs_type == "image":
            for cam in p.sim.cameras:
                ep[f"images/{cam}"] = rng.integers(
                    0, 255, (length, p.sim.image_height, p.sim.image_width, 3), dtype=np.uint8
                )
        eps.append(ep)
    store = EpisodeStore.from_episodes(
        eps, {"speed": [1.0] * n_episodes, "seed": range(n_episodes),
              "success_step": [length] * n_episodes}, {"fps": 50},
    )  # fmt: skip
    return label_store(store, p.label_time.bin_size, p.label_time.n_bins)


def train_rate(net: Any, train_ds: Any, batch_size: int, lr: float, steps: int) -> float:
    """Training samples/s of `net` on `train_ds`: the median of `steps` AdamW steps (data
    loading excluded), after two warm-up steps."""
    import torch

    opt = torch.optim.AdamW(net.parameters(), lr=lr)
    times = []
    for step in range(steps + 2):
        batch = train_ds.sample_batch(train_ds.random_indices(batch_size, 0, step))
        t0 = time.perf_counter()
        loss, _ = net(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t0)
    return batch_size / float(np.median(times[2:]))


def _cell(p: Params, model: str, steps: int, queries: int) -> dict[str, Any]:
    import torch

    from hactvq.experiment.common import obs_spec
    from hactvq.experiment.train import datasets
    from hactvq.models.policy import build_model, build_policy

    torch.manual_seed(0)
    torch.set_num_threads(p.experiment.torch_threads)
    store = _synthetic_store(p, n_episodes=4, length=max(2 * p.policy.chunk_size, 120))
    obs = obs_spec(p, store)
    low = build_model(p, model, "low", obs)
    train_ds, _, _ = datasets(p, store, p.train_gcact, seed=0)
    stats = {k: {"mean": np.zeros(d).tolist(), "std": np.ones(d).tolist()}
             for k, d in low.normalizer.dims.items()}
    low.set_normalizer_stats(stats)
    bs = p.train_gcact.batch_size
    train_sps = train_rate(low, train_ds, bs, p.train_gcact.lr, steps)

    high = None
    if MODELS[model].high is not None:
        high = build_model(p, model, "high", obs)
        high.set_normalizer_stats({k: stats[k] for k in high.normalizer.dims})
        high.eval()
    # Query at every control step: the per-step cost without open-loop chunk execution.
    # Each trained model's own variant (HACT-Vq: with TO, its N samples included).
    every_step = p.evaluate.model_copy(
        update={"n_action_steps": 1, "temporal_ensemble_coeff": None}
    )
    policy = build_policy(model, low.eval(), high, every_step).eval()
    policy.reset()
    torch.set_num_threads(1)  # as in rollouts: one thread per environment process
    obs_batch = train_ds.sample_batch(np.array([0]))
    obs = {k: obs_batch[k] for k in ("qpos", "env_state", "images") if k in obs_batch}
    lat = []
    with torch.inference_mode():
        for _ in range(queries + 3):
            t0 = time.perf_counter()
            policy.select_action(obs)
            lat.append(time.perf_counter() - t0)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    row = {
        "model": model,
        "obs": p.sim.obs_type if p.sim.obs_type == "state" else
        f"image {p.sim.image_height}x{p.sim.image_width} x{len(p.sim.cameras)}",
        "train_samples_per_s": round(train_sps, 1),
        # the low level's whole training at this rate: train_gcact.steps x batch_size samples
        "train_s_per_model": round(p.train_gcact.steps * bs / train_sps, 1),
        "peak_mem_mb": round(peak_mb, 1),
        "infer_ms_per_step": round(1000 * float(np.median(lat[3:])), 2),
    }
    return row | targets(p, model, row)


def targets(p: Params, model: str, row: dict[str, Any]) -> dict[str, Any]:
    """{"targets": {metric: {"max"|"min": value, "met": bool}}} for an image HACT-Vq row."""
    if p.sim.obs_type != "image" or model not in IMAGE_TARGETS:
        return {}
    out = {}
    for metric, kind, value in IMAGE_TARGETS[model]:
        met = row[metric] <= value if kind == "max" else row[metric] >= value
        out[metric] = {kind: value, "met": bool(met)}
    return {"targets": out}


def _with_target(row: dict[str, Any], metric: str, text: str) -> str:
    target = row.get("targets", {}).get(metric)
    if target is None:
        return text
    bound = f"<= {target['max']:g}" if "max" in target else f">= {target['min']:g}"
    return f"{text} ({bound}: {'met' if target['met'] else 'missed'})"


def run_cell(args: tuple[dict[str, Any], str, int, int]) -> dict[str, Any]:
    """One (params dict, model, timed steps, timed queries) cell, for a fresh process."""
    raw, model, steps, queries = args
    return _cell(Params.model_validate(raw), model, steps, queries)


def image_variant(p: Params) -> Params:
    """The same settings in image mode with one 120x160 `top` camera."""
    raw = p.model_dump(mode="json")
    raw["sim"].update(obs_type="image", cameras=["top"], image_height=120, image_width=160)
    return Params.model_validate(raw)


def bench_params(params_path: str, preset: str | None) -> tuple[Params, str]:
    """The params to time: a conf/ preset composed in memory, else a params file."""
    if preset is not None:
        return validate(compose_profile(preset), source=f"conf/{preset}.yaml"), f"conf/{preset}"
    return load_params(params_path), params_path


def run_bench(
    params_path: str = "params.yaml", quick: bool = False, models: list[str] | None = None,
    preset: str | None = None,
) -> list[dict[str, Any]]:  # fmt: skip
    from rich.console import Console
    from rich.table import Table

    p, source = bench_params(params_path, preset)
    steps, queries = (2, 5) if quick else (10, 50)
    models = models or ["act", "act_vq", "hact", "hact_vq"]
    rows = []
    ctx = mp.get_context("spawn")
    for cfg in (p,) if p.sim.obs_type == "image" else (p, image_variant(p)):
        for model in models:
            with ctx.Pool(1) as pool:  # a fresh process: its peak memory is this cell's alone
                rows.append(pool.apply(run_cell, ((cfg.model_dump(mode="json"), model,
                                                    steps, queries),)))
    table = Table(title=f"hactvq bench ({source}; batch {p.train_gcact.batch_size}, "
                  f"chunk {p.policy.chunk_size}, {p.experiment.torch_threads} train threads)")
    for col in ("model", "obs", "train samples/s", "train s/model", "peak MB",
                "infer ms/step"):  # fmt: skip
        table.add_column(col, justify="right")
    for r in rows:
        train = _with_target(r, "train_samples_per_s", f"{r['train_samples_per_s']:.1f}")
        infer = _with_target(r, "infer_ms_per_step", f"{r['infer_ms_per_step']:.2f}")
        table.add_row(r["model"], r["obs"], train, f"{r['train_s_per_model']:.1f}",
                      f"{r['peak_mem_mb']:.0f}", infer)  # fmt: skip
    Console(stderr=True).print(table)
    return rows
