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

`hactvq bench --levers` (issue 25) times the levers on a training step instead, each alone
and together, interleaved in one process (one model per lever from the same seed, rounds of a
few steps each in turn), so that a machine whose load drifts moves every lever alike: read the
speed-ups within one table, not figures across runs. The levers: `train_*.precision: bf16`,
channels_last CNN weights, one intra-op thread instead of `experiment.torch_threads`, no
augmentation (a bound on what a cheaper one could gain) and, with `--compile`,
`torch.compile` (its compile time shown apart). The baseline is fp32, as the params' other
settings say.
"""

from __future__ import annotations

import multiprocessing as mp
import resource
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from hactvq.config import Params, compose_profile, load_params, validate
from hactvq.registry import MODELS

# issue 12's targets for image observations on 2 cores: (metric, "max" | "min", value)
IMAGE_TARGETS = {
    "hact_vq": (("infer_ms_per_step", "max", 20.0), ("train_samples_per_s", "min", 100.0)),
}


def identity_stats(net: Any) -> dict[str, dict[str, list[float]]]:
    """Zero mean, unit std for every normalized input of `net` (an untrained network's
    stand-in for a store's statistics)."""
    return {
        k: {"mean": np.zeros(d).tolist(), "std": np.ones(d).tolist()}
        for k, d in net.normalizer.dims.items()
    }


def synthetic_store(p: Params, n_episodes: int, length: int) -> Any:
    """A labeled EpisodeStore of `n_episodes` random episodes of `length` steps, with the
    observations the params ask for (their cameras at their size, in image mode): data for
    timing and smoke-training a network, not for learning anything."""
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
        eps,
        {
            "speed": [1.0] * n_episodes,
            "seed": range(n_episodes),
            "success_step": [length] * n_episodes,
        },
        {"fps": 50},
    )
    return label_store(store, p.label_time.bin_size, p.label_time.n_bins)


def train_rate(
    net: Any, train_ds: Any, batch_size: int, lr: float, steps: int, warmup: int = 2
) -> float:
    """Training samples/s of `net` on `train_ds`: the median of `steps` AdamW steps (data
    loading excluded), after `warmup` steps (0: a check that it trains, not a timing)."""
    import torch

    opt = torch.optim.AdamW(net.parameters(), lr=lr)
    times = []
    for step in range(steps + warmup):
        batch = train_ds.sample_batch(train_ds.random_indices(batch_size, 0, step))
        t0 = time.perf_counter()
        loss, _ = net(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t0)
    return batch_size / float(np.median(times[warmup:]))


@dataclass(frozen=True)
class Lever:
    """One way to run a training step: a setting each, the baseline's where left out."""

    name: str
    precision: str = "fp32"  # "fp32" | "bf16": the autocast of the forward
    channels_last: bool = False  # the CNN's weights (and so its activations) NHWC
    compile: bool = False  # torch.compile of the whole model
    threads: int | None = None  # intra-op threads; None: experiment.torch_threads
    augment: bool = True  # False: policy.augment.kind none (a bound, not a setting to take)


LEVERS = (
    Lever("fp32 (baseline)"),
    Lever("bf16", precision="bf16"),
    Lever("channels_last", channels_last=True),
    Lever("1 thread", threads=1),
    Lever("no augment", augment=False),
    Lever("bf16 + channels_last", precision="bf16", channels_last=True),
)
# --compile: minutes of compiling per model on 2 cores, so asked for apart
COMPILE_LEVERS = (
    Lever("compile", compile=True),
    Lever("bf16 + compile", precision="bf16", compile=True),
)


def _lever_net(p: Params, model: str, obs: Any, lever: Lever) -> Any:
    """The low level as `lever` runs it, its weights the baseline's (seed 0)."""
    import torch

    from hactvq.models.policy import build_model

    if not lever.augment:
        raw = p.model_dump(mode="json")
        raw["policy"]["augment"]["kind"] = "none"
        p = Params.model_validate(raw)
    torch.manual_seed(0)
    net = build_model(p, model, "low", obs)
    net.set_normalizer_stats(identity_stats(net))
    if lever.channels_last:
        # 4-D weights NHWC: a convolution with a channels_last weight returns channels_last
        net.to(memory_format=torch.channels_last)
    return net


def _step(
    model: Any,
    opt: Any,
    params: list[Any],
    batch: dict[str, Any],
    precision: str,
    grad_clip: float | None,
) -> None:
    """One training step as training/loop.py's `_Trainer.update` takes it."""
    import math

    import torch

    from hactvq.training.device import autocast

    with autocast(torch.device("cpu"), precision):
        loss, _ = model(batch)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(params, grad_clip or math.inf)
    opt.step()


def _lever_cell(p: Params, model: str, rounds: int, levers: tuple[Lever, ...]) -> list[dict]:
    """Samples/s of every lever on `model`, interleaved: `rounds` rounds of 2 steps per lever
    (the first round a warm-up, where torch.compile compiles)."""
    import torch

    from hactvq.experiment.common import obs_spec
    from hactvq.experiment.train import datasets
    from hactvq.training.loop import build_optimizer

    threads = p.experiment.torch_threads
    torch.set_num_threads(threads)
    store = synthetic_store(p, n_episodes=4, length=max(2 * p.policy.chunk_size, 120))
    obs = obs_spec(p, store)
    train_ds, _, _ = datasets(p, store, p.train_gcact, seed=0)
    cfg = p.train_gcact
    runs = []
    for lever in levers:
        net = _lever_net(p, model, obs, lever).train()
        opt = build_optimizer(
            net, lr=cfg.lr, weight_decay=cfg.weight_decay, backbone_lr=cfg.backbone_lr
        )
        params = [q for g in opt.param_groups for q in g["params"]]
        runs.append((lever, torch.compile(net) if lever.compile else net, opt, params))
    times: dict[str, list[float]] = {lever.name: [] for lever in levers}
    warmup: dict[str, float] = {}
    per_round = 2
    for r in range(rounds + 1):
        for lever, net, opt, params in runs:
            torch.set_num_threads(lever.threads or threads)
            for i in range(per_round):
                step = r * per_round + i  # every lever sees the same batches
                batch = train_ds.sample_batch(train_ds.random_indices(cfg.batch_size, 0, step))
                t0 = time.perf_counter()
                _step(net, opt, params, batch, lever.precision, cfg.grad_clip)
                dt = time.perf_counter() - t0
                if r == 0:
                    warmup[lever.name] = warmup.get(lever.name, 0.0) + dt
                else:
                    times[lever.name].append(dt)
    torch.set_num_threads(threads)
    base = cfg.batch_size / float(np.median(times[levers[0].name]))
    rows = []
    for lever in levers:
        sps = cfg.batch_size / float(np.median(times[lever.name]))
        row = {
            "model": model,
            "obs": _obs_name(p),
            "lever": lever.name,
            "train_samples_per_s": round(sps, 1),
            "speedup": round(sps / base, 3),
        }
        if lever.compile:  # the warm-up round less two steps at the compiled rate
            row["compile_s"] = round(warmup[lever.name] - per_round / sps * cfg.batch_size, 1)
        rows.append(row)
    return rows


def run_lever_cell(args: tuple[dict[str, Any], str, int, bool]) -> list[dict[str, Any]]:
    """One (params dict, model, rounds, with compile) lever table, for a fresh process."""
    raw, model, rounds, with_compile = args
    levers = LEVERS + (COMPILE_LEVERS if with_compile else ())
    return _lever_cell(Params.model_validate(raw), model, rounds, levers)


def _obs_name(p: Params) -> str:
    if p.sim.obs_type == "state":
        return "state"
    return f"image {p.sim.image_height}x{p.sim.image_width} x{len(p.sim.cameras)}"


def _cell(p: Params, model: str, steps: int, queries: int, warmup: int = 2) -> dict[str, Any]:
    """One model's row: training samples/s and ms per policy query, each the median after
    `warmup` untimed steps and `warmup + 1` untimed queries (0: a check, as the paper dry run's)."""
    import torch

    from hactvq.experiment.common import obs_spec
    from hactvq.experiment.train import datasets
    from hactvq.models.policy import build_model, build_policy

    torch.manual_seed(0)
    torch.set_num_threads(p.experiment.torch_threads)
    store = synthetic_store(p, n_episodes=4, length=max(2 * p.policy.chunk_size, 120))
    obs = obs_spec(p, store)
    low = build_model(p, model, "low", obs)
    train_ds, _, _ = datasets(p, store, p.train_gcact, seed=0)
    low.set_normalizer_stats(identity_stats(low))
    bs = p.train_gcact.batch_size
    train_sps = train_rate(low, train_ds, bs, p.train_gcact.lr, steps, warmup)

    high = None
    if MODELS[model].high is not None:
        high = build_model(p, model, "high", obs)
        high.set_normalizer_stats(identity_stats(high))
        high.eval()
    # Query at every control step: the per-step cost without open-loop chunk execution.
    # Each trained model's own variant (HACT-Vq: with TO, its N samples included).
    every_step = p.evaluate.model_copy(
        update={"n_action_steps": 1, "temporal_ensemble_coeff": None}
    )
    policy = build_policy(model, low.eval(), high, every_step).eval()
    policy.reset()
    torch.set_num_threads(1)  # as in rollouts (evaluate.torch_threads: 1)
    obs_batch = train_ds.sample_batch(np.array([0]))
    obs = {k: obs_batch[k] for k in ("qpos", "env_state", "images") if k in obs_batch}
    lat = []
    with torch.inference_mode():
        for _ in range(queries + warmup + 1):
            t0 = time.perf_counter()
            policy.select_action(obs)
            lat.append(time.perf_counter() - t0)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    row = {
        "model": model,
        "obs": _obs_name(p),
        "train_samples_per_s": round(train_sps, 1),
        # the low level's whole training at this rate: train_gcact.steps x batch_size samples
        "train_s_per_model": round(p.train_gcact.steps * bs / train_sps, 1),
        "peak_mem_mb": round(peak_mb, 1),
        "infer_ms_per_step": round(1000 * float(np.median(lat[warmup + 1 :])), 2),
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
    params_path: str = "params.yaml",
    quick: bool = False,
    models: list[str] | None = None,
    preset: str | None = None,
) -> list[dict[str, Any]]:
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
                rows.append(
                    pool.apply(run_cell, ((cfg.model_dump(mode="json"), model, steps, queries),))
                )
    table = Table(
        title=f"hactvq bench ({source}; batch {p.train_gcact.batch_size}, "
        f"chunk {p.policy.chunk_size}, {p.experiment.torch_threads} train threads)"
    )
    for col in ("model", "obs", "train samples/s", "train s/model", "peak MB", "infer ms/step"):
        table.add_column(col, justify="right")
    for r in rows:
        train = _with_target(r, "train_samples_per_s", f"{r['train_samples_per_s']:.1f}")
        infer = _with_target(r, "infer_ms_per_step", f"{r['infer_ms_per_step']:.2f}")
        table.add_row(
            r["model"],
            r["obs"],
            train,
            f"{r['train_s_per_model']:.1f}",
            f"{r['peak_mem_mb']:.0f}",
            infer,
        )
    Console(stderr=True).print(table)
    return rows


def run_levers(
    params_path: str = "params.yaml",
    quick: bool = False,
    models: list[str] | None = None,
    preset: str | None = None,
    with_compile: bool = False,
) -> list[dict[str, Any]]:
    """`hactvq bench --levers [--compile]`: every lever's training samples/s on the params as
    they are."""
    from rich.console import Console
    from rich.table import Table

    p, source = bench_params(params_path, preset)
    rounds = 1 if quick else 12
    rows: list[dict[str, Any]] = []
    ctx = mp.get_context("spawn")
    for model in models or ["act", "hact_vq"]:
        with ctx.Pool(1) as pool:  # a fresh process per model: no compiled graph carried over
            rows += pool.apply(
                run_lever_cell, ((p.model_dump(mode="json"), model, rounds, with_compile),)
            )
    table = Table(
        title=f"hactvq bench --levers ({source}; batch {p.train_gcact.batch_size}, "
        f"{p.experiment.torch_threads} threads; interleaved in one process per model)"
    )
    for col in ("model", "obs", "lever", "train samples/s", "x baseline", "compile s"):
        table.add_column(col, justify="right")
    for r in rows:
        compile_s = f"{r['compile_s']:.1f}" if "compile_s" in r else ""
        table.add_row(
            r["model"],
            r["obs"],
            r["lever"],
            f"{r['train_samples_per_s']:.1f}",
            f"{r['speedup']:.2f}",
            compile_s,
        )
    Console(stderr=True).print(table)
    return rows
