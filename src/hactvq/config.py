"""Validated experiment settings: pydantic models mirroring `params.yaml`, one per section.

`params.yaml` is the single source of truth. Every model forbids unknown keys and has no
defaults for experiment settings, so a typo or a missing key stops a stage before it writes
anything, with a one-line message that names the key (`ConfigError`). Types are strict (no
`true` or `"4"` or `4.0` for an int; a float takes an int), floats are finite, counts have upper
bounds, and the root checks the settings against the tasks' scenes (`hactvq.task_registry`).
Every field has a one-line description, which `dumps_params` writes as a comment above its key
in a composed params file, so `params.yaml` explains itself.

Loading goes through Hydra's compose API (never `@hydra.main`, which litters `outputs/`), so
a stage can be run by hand with overrides: `python stages/train_gcact.py train_gcact.steps=10`.
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path
from typing import Annotated, Any, Literal, NamedTuple, get_args, get_origin

import yaml
from omegaconf import OmegaConf
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from hactvq.io import atomic_path, one_line
from hactvq.registry import (
    ARGMAX_MODELS,
    ARGMAX_SUFFIX,
    HIERARCHICAL_MODELS,
    MODELS,
    PAPER_RULE_MODELS,
    PAPER_RULE_SUFFIX,
)
from hactvq.task_registry import TASK_REGISTRY, episode_length

Task = Literal["transfer_cube", "insertion", "cube_stack", "cube_drop"]
ModelName = Literal[tuple(MODELS)]  # type: ignore[valid-type]  # the registry's models
PositiveFloat = Annotated[float, Field(gt=0)]
Fraction = Annotated[float, Field(ge=0, lt=1)]

# Upper bounds on counts stop a slip (1e9 for 1e3, an extra zero) before a stage allocates or
# loops for days. Each is far above any run of this pipeline; raise one if a real run needs it.
MAX_EPISODES = 100_000  # demonstrations per dataset, rollouts per evaluation
MAX_CONTROL_STEPS = 100_000  # 50 Hz control steps: over half an hour of robot time
MAX_TRAIN_STEPS = 10_000_000  # optimizer steps (and their log/val/ckpt periods): weeks on a GPU
MAX_BATCH = 65_536  # samples per training step or per inference batch
MAX_WORKERS = 256  # processes or threads on one machine
MAX_PIXELS = 4096  # an image side: MuJoCo's offscreen buffer is grown to fit it
MAX_WIDTH = 16_384  # model widths: d_model, feed-forward, latent, code and backbone channels
MAX_LAYERS = 128  # transformer layers or attention heads
MAX_CODES = 65_536  # codebook entries (n, m)
MAX_SAMPLES = 10_000  # forward passes per query or per validation (n_samples, val_batches)
# AdamW moves every weight by about lr per step: at 1 a step already jumps across the scale of
# the weights (0.01-0.1) and the loss is NaN within steps (1e6: at step 1); ACT trains at 1e-5,
# this project at 1e-3.
MAX_LR = 1.0

# numpy refuses negative seeds; 32 bits is the range of its legacy np.random.seed
Seed = Annotated[int, Field(ge=0, lt=2**32)]
Episodes = Annotated[int, Field(gt=0, le=MAX_EPISODES)]
ControlSteps = Annotated[int, Field(gt=0, le=MAX_CONTROL_STEPS)]
TrainSteps = Annotated[int, Field(gt=0, le=MAX_TRAIN_STEPS)]
BatchSize = Annotated[int, Field(gt=0, le=MAX_BATCH)]
Workers = Annotated[int, Field(gt=0, le=MAX_WORKERS)]
Pixels = Annotated[int, Field(gt=0, le=MAX_PIXELS)]
Width = Annotated[int, Field(gt=0, le=MAX_WIDTH)]
Layers = Annotated[int, Field(gt=0, le=MAX_LAYERS)]
Codes = Annotated[int, Field(gt=0, le=MAX_CODES)]
Samples = Annotated[int, Field(gt=0, le=MAX_SAMPLES)]
LearningRate = Annotated[float, Field(gt=0, le=MAX_LR)]


class ConfigError(ValueError):
    """A params file that is unreadable or invalid. Its message is one line naming the key."""


class Section(BaseModel):
    # strict: YAML's `true` is not 1 and `"4"` or `1e9` (a float to OmegaConf) is not an int.
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


# --------------------------------------------------------------------------- experiment


def _check_model_lists(
    where: str,
    models: list[str],
    high_models: list[str],
    argmax_models: list[str],
    paper_rule_models: list[str],
) -> None:
    """`high_models`, `argmax_models` and `paper_rule_models` are spelled out because DVC
    cannot filter a list: check them against `models` and the registry."""
    hier = [m for m in models if m in HIERARCHICAL_MODELS]
    if high_models != hier:
        raise ValueError(
            f"{where}.high_models must list the hierarchical models of {where}.models "
            f"in order: {hier}, got {high_models}"
        )
    for key, listed, able, lacking in (
        ("argmax_models", argmax_models, ARGMAX_MODELS, "have no argmax variant"),
        (
            "paper_rule_models",
            paper_rule_models,
            PAPER_RULE_MODELS,
            "have no TO-Transformer high level to choose by the paper's rule",
        ),
    ):
        stray = [m for m in listed if m not in models]
        if stray:
            raise ValueError(f"{where}.{key} {stray} are not in {where}.models")
        unable = [m for m in listed if m not in able]
        if unable:
            raise ValueError(f"{where}.{key} {unable} {lacking} (those that do: {list(able)})")


def _check_unique(where: str, **lists: list[Any]) -> None:
    for name, values in lists.items():
        if len(set(values)) != len(values):
            raise ValueError(f"{where}.{name} has duplicates: {values}")


class MoreSeedsConfig(Section):
    """More training seeds for a sub-matrix: every task of the sweep x these dists x these
    models. DVC expands a matrix as a full product, so a study that wants three seeds only
    where the comparison is made (Table I's ACT and HACT-Vq, uniform and normal) runs this
    block as stage groups of its own (`*_more_seeds` in dvc.yaml); empty lists: none."""

    train_seeds: list[Seed] = Field(
        description="extra training seeds, none of them in experiment.train_seeds"
    )
    dists: list[str] = Field(
        description="the speed distributions that get them: of experiment.dists"
    )
    models: list[ModelName] = Field(description="the models that get them: of experiment.models")
    high_models: list[ModelName] = Field(description="the hierarchical ones of models, in order")
    argmax_models: list[ModelName] = Field(
        description="the ones of models also evaluated with argmax codes"
    )
    paper_rule_models: list[ModelName] = Field(
        description="the ones of models also evaluated with the paper's selection rule"
    )

    @model_validator(mode="after")
    def _lists(self) -> MoreSeedsConfig:
        _check_unique(
            "experiment.more_seeds",
            train_seeds=self.train_seeds,
            dists=self.dists,
            models=self.models,
        )
        _check_model_lists(
            "experiment.more_seeds",
            self.models,
            self.high_models,
            self.argmax_models,
            self.paper_rule_models,
        )
        return self


class Evaluation(NamedTuple):
    """One evaluation of a sweep: `variant` is the model, its argmax twin (HACT-Vq w/o TO) or
    its paper-rule twin (HACT-Vq with the paper's selection rule)."""

    task: str
    dist: str
    model: str
    variant: str
    train_seed: int


class ExperimentConfig(Section):
    """The sweep: DVC `matrix` stages expand these lists (and `more_seeds`' lists).

    `high_models` (train_to), `argmax_models` (evaluate_argmax: HACT-Vq w/o TO) and
    `paper_rule_models` (evaluate_paper_rule: HACT-Vq under the paper's selection rule, the
    same trained models) are spelled out because DVC cannot filter a list; they are checked
    against `models`.
    """

    name: str = Field(min_length=1, description="MLflow experiment that every stage logs to")
    train_seeds: list[Seed] = Field(
        min_length=1,
        description="training seeds (a DVC matrix axis): one model per seed and cell, each seed "
        "setting its initial weights, batches and train/val split",
    )
    device: Literal["auto", "cpu", "cuda"] = Field(
        description="auto: cuda when available, else cpu"
    )
    torch_threads: Workers = Field(description="torch's intra-op CPU threads in training")
    tasks: list[Task] = Field(min_length=1, description="simulated tasks of the sweep")
    dists: list[str] = Field(
        min_length=1, description="speed distributions of the sweep: keys of speed_dists"
    )
    models: list[ModelName] = Field(
        min_length=1, description=f"models trained and evaluated: {', '.join(MODELS)}"
    )
    high_models: list[ModelName] = Field(
        description="the hierarchical ones of models, in order: their high level is train_to's"
    )
    argmax_models: list[ModelName] = Field(
        description="also evaluated with argmax codes instead of TO: HACT-Vq (w/o TO)"
    )
    paper_rule_models: list[ModelName] = Field(
        description="also evaluated with the paper's selection rule (floor 0: least expected "
        "time among all samples) in place of evaluate.selection's: HACT-Vq (paper's rule)"
    )
    more_seeds: MoreSeedsConfig = Field(
        description="more training seeds for a sub-matrix (tasks x its dists x its models)"
    )

    @model_validator(mode="after")
    def _model_lists(self) -> ExperimentConfig:
        _check_unique(
            "experiment",
            tasks=self.tasks,
            dists=self.dists,
            models=self.models,
            train_seeds=self.train_seeds,
        )
        _check_model_lists(
            "experiment",
            self.models,
            self.high_models,
            self.argmax_models,
            self.paper_rule_models,
        )
        more = self.more_seeds
        for name, outer in (
            ("dists", self.dists),
            ("models", self.models),
            ("argmax_models", self.argmax_models),
            ("paper_rule_models", self.paper_rule_models),
        ):
            stray = [v for v in getattr(more, name) if v not in outer]
            if stray:
                raise ValueError(
                    f"experiment.more_seeds.{name} {stray} are not in experiment.{name}"
                )
        twice = sorted(set(more.train_seeds) & set(self.train_seeds))
        if twice:
            raise ValueError(
                f"experiment.more_seeds.train_seeds {twice} are already in experiment.train_seeds"
            )
        return self

    def seeds_of(self, dist: str, model: str) -> list[int]:
        """The training seeds of one (dist, model) cell, `more_seeds` included."""
        more = self.more_seeds
        extra = more.train_seeds if dist in more.dists and model in more.models else []
        return [*self.train_seeds, *extra]

    def evaluations(self) -> list[Evaluation]:
        """Every evaluation the DAG runs, dataset by dataset: dvc.yaml's `evaluate`,
        `evaluate_argmax` and `evaluate_paper_rule` stages over this matrix, and their
        `_more_seeds` twins over `more_seeds`' sub-matrix, whose own `argmax_models` and
        `paper_rule_models` say which get those variants. The one enumeration that a study's
        progress and a report's file filter both read."""
        more = self.more_seeds
        out = []
        for task, dist, model in (
            (t, d, m) for t in self.tasks for d in self.dists for m in self.models
        ):
            runs = [(s, self.argmax_models, self.paper_rule_models) for s in self.train_seeds]
            if dist in more.dists and model in more.models:
                runs += [(s, more.argmax_models, more.paper_rule_models) for s in more.train_seeds]
            for seed, argmax_models, paper_rule_models in runs:
                out.append(Evaluation(task, dist, model, model, seed))
                if model in argmax_models:
                    out.append(Evaluation(task, dist, model, model + ARGMAX_SUFFIX, seed))
                if model in paper_rule_models:
                    out.append(Evaluation(task, dist, model, model + PAPER_RULE_SUFFIX, seed))
        return out


def experiment_as_run(raw: dict[str, Any]) -> ExperimentConfig:
    """A params dict's `experiment` section, read as it was run: one written before
    `paper_rule_models` existed (a committed study's params.yaml) evaluated no paper-rule
    variant, so its absent lists read as []. A params file itself has no such default."""
    more = raw.get("more_seeds")
    section = {"paper_rule_models": [], **raw}
    if isinstance(more, dict):
        section["more_seeds"] = {"paper_rule_models": [], **more}
    return ExperimentConfig.model_validate(section)


class TrackingConfig(Section):
    """MLflow logging. No stage declares it, so a change reruns nothing."""

    enabled: bool = Field(description="log runs, params, metrics and videos to MLflow")
    n_videos: Annotated[int, Field(ge=0, le=MAX_EPISODES)] = Field(
        description="rollouts per evaluation saved as mp4"
    )
    n_failure_videos: Annotated[int, Field(ge=0, le=MAX_EPISODES)] = Field(
        description="failed rollouts per evaluation replayed (same seeds) and saved as mp4"
    )


class ExecutorConfig(Section):
    """Where `hactvq study run` runs a study's datasets (issue 31, `hactvq.executors`): here,
    dataset after dataset (local), or one submitit job per dataset (Slurm, or submitit's local
    executor), each in its own clone, through a shared DVC remote and MLflow server. No stage
    declares it, so a change reruns nothing."""

    kind: Literal["local", "submitit"] = Field(
        description="local: dataset after dataset in .studies/NAME; submitit: a job per dataset "
        "(`hactvq study run --executor` overrides it)"
    )
    cluster: Literal["slurm", "local", "debug"] | None = Field(
        description="submitit's cluster: slurm, local (a process per job on this machine), debug "
        "(in this process); null: slurm where sbatch is found, else local"
    )
    folder: str = Field(
        description="submitit's folder of job logs and pickles, one subfolder per job id, on a "
        "filesystem the jobs share with this machine (relative: to the repository)"
    )
    workdir: str = Field(
        description="where a job clones the study, a folder per dataset; $VARS are expanded on "
        "the job's machine ($TMPDIR/hactvq: node-local; a shared path lets a retry reuse it)"
    )
    repo: str | None = Field(
        description="the git URL or path the jobs clone the study's commit from (push it first); "
        "null: this repository's folder, on a filesystem the jobs share"
    )
    dvc_remote: str | None = Field(
        description="the DVC remote every job pulls from and pushes to: a shared folder, "
        "s3://bucket/path, ... (relative: to the repository); required by submitit"
    )
    tracking_uri: str | None = Field(
        description="MLflow tracking URI of the study's stages, every job's included: an `mlflow "
        "server` (http://host:5000), which submitit needs; null: MLFLOW_TRACKING_URI, else "
        "the repository's mlflow.db"
    )
    cpus: Workers = Field(description="CPUs per job (Slurm's --cpus-per-task)")
    gpus: Annotated[int, Field(ge=0, le=64)] = Field(description="GPUs per job (--gpus-per-node)")
    mem_gb: Annotated[float, Field(gt=0, le=65_536)] = Field(description="memory per job, GB")
    timeout_min: Annotated[int, Field(gt=0, le=60 * 24 * 60)] = Field(
        description="time limit per job in minutes; at the limit, or preempted, the job pushes "
        "what finished and is requeued"
    )
    partition: str | None = Field(description="Slurm partition; null: the cluster's default")
    slurm_extra: dict[str, str] = Field(
        description="more sbatch options, without dashes ({account: x, qos: y, constraint: z})"
    )
    parallel: Workers = Field(
        description="jobs running at once on Slurm (the array's parallelism); submitit's local "
        "executor runs every job at once"
    )
    max_retries: Annotated[int, Field(ge=0, le=100)] = Field(
        description="resubmissions of a job that failed, each resuming from the DVC remote"
    )
    max_requeues: Annotated[int, Field(ge=0, le=100)] = Field(
        description="requeues of a job at its time limit or preempted (submitit's max_num_timeout)"
    )


# --------------------------------------------------------------------------- simulation


class RenderConfig(Section):
    """How the cameras render: demos and rollouts must render identically."""

    shadows: bool = Field(description="cast shadows (about 10x slower on a CPU rasteriser)")
    multisamples: Annotated[int, Field(ge=0, le=32)] = Field(
        description="MSAA samples of the offscreen buffer (0: off); drivers allow at most 8 to 32"
    )
    fovy: dict[str, Annotated[float, Field(gt=0, lt=180)]] = Field(
        description="vertical field of view in degrees per camera, replacing the scene's "
        "(gym-aloha's top camera: 78); {}: the scene's. A narrower one zooms onto the table"
    )
    mesh_detail: Annotated[float, Field(gt=0, le=1)] = Field(
        description="fraction of their triangles the drawn meshes keep (1: the scene's meshes); "
        "below 1 the cameras draw decimated copies (a frame costs about its triangles), the "
        "physics unchanged"
    )


class SimConfig(Section):
    obs_type: Literal["state", "image"] = Field(
        description="state: qpos + env_state; image: cameras + qpos"
    )
    cameras: list[str] = Field(
        description="the policy's cameras in image mode; checked against the scenes in either mode"
    )
    image_height: Pixels = Field(description="camera image height in pixels")
    image_width: Pixels = Field(description="camera image width in pixels")
    render: RenderConfig = Field(description="renderer settings")
    hold_steps: Annotated[int, Field(ge=0, le=MAX_CONTROL_STEPS)] = Field(
        description="steps the expert holds still after its plan ends"
    )
    settle_steps: Annotated[int, Field(ge=0, le=MAX_CONTROL_STEPS)] = Field(
        description="control steps (20 ms each) the drawn objects fall and come to rest, arms "
        "held at the start pose, before the first observation of a demo or rollout; 0: none"
    )

    @model_validator(mode="after")
    def _cameras_for_images(self) -> SimConfig:
        if self.obs_type == "image" and not self.cameras:
            raise ValueError("sim.cameras must name at least one camera when sim.obs_type=image")
        if len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"sim.cameras has duplicates: {self.cameras}")
        return self


class ConstSpeed(Section):
    """Every episode at one speed."""

    kind: Literal["const"] = Field(description="const: every episode at the same speed factor v")
    speed: PositiveFloat = Field(description="v: the speed factor (2: twice as fast as ACT's plan)")

    @property
    def fastest(self) -> float:
        """The highest speed drawn: it gives the shortest episode."""
        return self.speed

    @property
    def slowest(self) -> float:
        """The lowest speed drawn: it gives the longest episode."""
        return self.speed


class UniformSpeed(Section):
    """Uniform on [low, high]."""

    kind: Literal["uniform"] = Field(description="uniform: v drawn uniformly from [low, high]")
    low: PositiveFloat = Field(description="slowest speed factor v")
    high: PositiveFloat = Field(description="fastest speed factor v: it sets the shortest episode")

    @property
    def fastest(self) -> float:
        return self.high

    @property
    def slowest(self) -> float:
        return self.low

    @model_validator(mode="after")
    def _range(self) -> UniformSpeed:
        _check_range(self.low, self.high)
        return self


class NormalSpeed(Section):
    """Truncated normal on [low, high]."""

    kind: Literal["normal"] = Field(
        description="normal: v from a normal(mean, std) truncated to [low, high]"
    )
    mean: PositiveFloat = Field(description="mean of v before truncation")
    std: PositiveFloat = Field(description="standard deviation of v before truncation")
    low: PositiveFloat = Field(description="slowest speed factor v")
    high: PositiveFloat = Field(description="fastest speed factor v: it sets the shortest episode")

    @property
    def fastest(self) -> float:
        return self.high

    @property
    def slowest(self) -> float:
        return self.low

    @model_validator(mode="after")
    def _range(self) -> NormalSpeed:
        _check_range(self.low, self.high)
        if not self.low <= self.mean <= self.high:
            raise ValueError(f"mean={self.mean} is outside [low={self.low}, high={self.high}]")
        return self


class SpeedMode(Section):
    """One population of a bimodal distribution: a normal truncated to its [low, high]."""

    mean: PositiveFloat = Field(description="mean speed factor v of this population")
    std: PositiveFloat = Field(description="standard deviation of v in this population")


class BimodalSpeed(Section):
    """A fast and a slow operator population: a mixture of truncated normals on [low, high]."""

    kind: Literal["bimodal"] = Field(
        description="bimodal: a fast and a slow population of operators, truncated normals"
    )
    low: PositiveFloat = Field(description="slowest speed factor v")
    high: PositiveFloat = Field(description="fastest speed factor v: it sets the shortest episode")
    fast: SpeedMode = Field(description="the fast (expert) operators; mean above slow.mean")
    slow: SpeedMode = Field(description="the slow (novice) operators")
    weights: Annotated[list[Annotated[float, Field(ge=0)]], Field(min_length=2, max_length=2)] = (
        Field(description="(fast, slow): mixture weights of the populations, summing to 1")
    )

    @property
    def fastest(self) -> float:
        return self.high

    @property
    def slowest(self) -> float:
        return self.low

    @model_validator(mode="after")
    def _range(self) -> BimodalSpeed:
        _check_range(self.low, self.high)
        if not math.isclose(sum(self.weights), 1.0, abs_tol=1e-6):
            raise ValueError(f"weights (fast, slow) must sum to 1, got {self.weights}")
        if self.fast.mean <= self.slow.mean:
            raise ValueError(f"fast.mean={self.fast.mean} must exceed slow.mean={self.slow.mean}")
        for name, mode in (("fast", self.fast), ("slow", self.slow)):
            if not self.low <= mode.mean <= self.high:
                raise ValueError(
                    f"{name}.mean={mode.mean} is outside [low={self.low}, high={self.high}]"
                )
        return self


def _check_range(low: float, high: float) -> None:
    if low > high:
        raise ValueError(f"low={low} must not exceed high={high}")


SPEED_KINDS = ("const", "uniform", "normal", "bimodal")
SpeedDist = Annotated[
    ConstSpeed | UniformSpeed | NormalSpeed | BimodalSpeed, Field(discriminator="kind")
]


class GenerateDemosConfig(Section):
    """The scripted experts' demonstrations, one dataset per (task, dist)."""

    n_episodes: dict[Task, Episodes] = Field(
        description="successful demonstrations per dataset, by task (the paper: 100 for "
        "transfer_cube and insertion, 300 for cube_stack and cube_drop)"
    )
    seed: Seed = Field(
        description="episode e is seeded seed + e, so datasets of different sizes share a prefix"
    )
    max_attempts_factor: Annotated[float, Field(gt=0, le=100)] = Field(
        description="give up after factor * n_episodes attempts (above 100 the expert is broken)"
    )
    n_workers: Workers = Field(description="simulation processes")


class LabelTimeConfig(Section):
    """Time labels (Sec. IV-C): T_i, the steps from frame i to its episode's end, binned."""

    bin_size: ControlSteps = Field(description="control steps per time-cost bin of T_i")
    n_bins: Annotated[int, Field(ge=2, le=MAX_CONTROL_STEPS)] = Field(
        description="time-cost bins, one TO logit each; T_i past n_bins * bin_size is in the "
        "last; at least 2 (one bin tells no fast plan from a slow one)"
    )


# --------------------------------------------------------------------------- models


class BackboneConfig(Section):
    """The image backbone's architecture (its pretrained weights are a training choice)."""

    widths: Annotated[list[Width], Field(min_length=4, max_length=4)] = Field(
        description="ResNet-18 stage widths (image mode only); torchvision's: 64, 128, 256, 512"
    )
    norm: Literal["batch", "group"] = Field(
        description="ResNet normalization: batch (ACT's; its statistics frozen when "
        "backbone_weights loads a file, as ACT does) or group (batch-independent: "
        "diffusion_policy's for CNNs trained from scratch)"
    )
    dilation: bool = Field(
        description="DETR's DC5: layer4 dilated instead of strided, so stride 16 instead of 32 "
        "and 4x the image tokens (a small object spans more of the feature map); same weights"
    )


class AugmentConfig(Section):
    """Camera-image augmentation in training only (image mode): a CNN trained from scratch on
    100 demonstrations overfits its pixels without it (DrQ, diffusion_policy)."""

    kind: Literal["none", "shift", "crop"] = Field(
        description="none; shift: DrQ's random shift (edge-padded by shift_pad, cropped back to "
        "the image size; eval sees the image as it is); crop: diffusion_policy's random crop of "
        "crop_fraction of each side (eval: the centre crop)"
    )
    shift_pad: Annotated[int, Field(ge=0, le=MAX_PIXELS)] = Field(
        description="shift: padding in pixels, so shifts of up to +-shift_pad (DrQ: 4 at 84x84)"
    )
    crop_fraction: Annotated[float, Field(gt=0, le=1)] = Field(
        description="crop: the crop's sides as a fraction of the image's (diffusion_policy: "
        "76/84, 0.9)"
    )


class PolicyConfig(Section):
    """What every low-level model (ACT, ACT-Vq, HACT, HACT-Vq's GC-ACT) shares."""

    chunk_size: ControlSteps = Field(
        description="k: actions per chunk a_{i:i+k} (paper Sec. III-A); fits the shortest episode"
    )
    subgoal_offset: ControlSteps = Field(
        description="j - i: steps from s_i to its subgoal s_j; shorter than the shortest episode"
    )
    d_model: Width = Field(description="transformer width")
    n_heads: Layers = Field(description="attention heads; they must divide d_model")
    dim_feedforward: Width = Field(description="feed-forward width of every transformer layer")
    n_encoder_layers: Layers = Field(description="layers of the observation encoder")
    n_decoder_layers: Layers = Field(description="layers of the action decoder (k queries)")
    n_latent_encoder_layers: Layers = Field(
        description="layers of phi_h and phi_z (GC-ACT) or of ACT's CVAE encoder"
    )
    dropout: Fraction = Field(description="dropout of every transformer layer")
    backbone: BackboneConfig = Field(
        description="the ResNet-18 of the camera images (image mode), at both levels"
    )
    augment: AugmentConfig = Field(
        description="augmentation of the camera images in training (image mode), at both levels"
    )

    @model_validator(mode="after")
    def _heads(self) -> PolicyConfig:
        _check_heads(self.d_model, self.n_heads, "policy")
        return self


def _check_heads(d_model: int, n_heads: int, where: str) -> None:
    if d_model % n_heads:
        raise ValueError(f"{where}.d_model={d_model} is not divisible by n_heads={n_heads}")


class ActConfig(Section):
    """ACT (Zhao et al. 2023): a Gaussian CVAE style, no subgoal."""

    latent_dim: Width = Field(description="dimension of the Gaussian style latent z")
    kl_weight: Annotated[float, Field(ge=0)] = Field(
        description="weight of the KL term beside the L1 action loss"
    )


class VQConfig(Section):
    """What every vector quantizer of a model shares (vq.py, eq. 3)."""

    commitment_weight: Annotated[float, Field(ge=0)] = Field(
        description="beta: weight of the commitment term ||x - sg[x_q]||^2 (the paper's eq. 3: 1)"
    )
    revive_dead_codes: bool = Field(
        description="re-initialize a dead code from a recent encoder output"
    )
    dead_code_window: TrainSteps = Field(
        description="training steps without use after which a code is dead"
    )
    revive_until: TrainSteps | None = Field(
        description="no revival after this many training steps, so that the decoder learns the "
        "last revived codes; null: revive throughout"
    )


class VQStyleConfig(Section):
    """ACT-Vq: ACT with a vector-quantized style."""

    n_style_codes: Codes = Field(description="m: style codebook entries")
    style_code_dim: Width = Field(description="dimension of each style code")
    style_weight: Annotated[float, Field(ge=0)] = Field(
        description="weight of the style VQ loss (eq. 3) beside the L1 action loss"
    )
    vq: VQConfig = Field(description="the style quantizer's settings")


class HactConfig(Section):
    """HACT: GC-ACT with continuous subgoal and style (no VQ)."""

    subgoal_code_dim: Width = Field(description="dimension of the subgoal embedding h")
    style_code_dim: Width = Field(description="dimension of the Gaussian style latent z")
    kl_weight: Annotated[float, Field(ge=0)] = Field(
        description="weight of the style's KL(q(z) || N(0, I)) beside the L1 action loss"
    )


class HactVqConfig(Section):
    """HACT-Vq's GC-ACT: the subgoal and style codebooks (eqs. 2-7)."""

    n_subgoal_codes: Codes = Field(description="n: subgoal codebook entries (codes h^q)")
    n_style_codes: Codes = Field(description="m: style codebook entries (codes z^q)")
    subgoal_code_dim: Width = Field(description="dimension of each subgoal code")
    style_code_dim: Width = Field(description="dimension of each style code")
    subgoal_weight: Annotated[float, Field(ge=0)] = Field(
        description="c1: weight of the subgoal VQ loss (eq. 7)"
    )
    style_weight: Annotated[float, Field(ge=0)] = Field(
        description="c2: weight of the style VQ loss (eq. 7)"
    )
    vq: VQConfig = Field(description="settings of both quantizers, subgoal and style")


class ModelsConfig(Section):
    """What sets each low-level model apart."""

    act: ActConfig = Field(description="ACT (Zhao et al. 2023): a Gaussian CVAE style")
    act_vq: VQStyleConfig = Field(description="ACT-Vq: ACT with a vector-quantized style")
    hact: HactConfig = Field(description="HACT: GC-ACT with a continuous subgoal and style (no VQ)")
    hact_vq: HactVqConfig = Field(
        description="HACT-Vq's GC-ACT: subgoal and style codebooks (eqs. 2-7)"
    )


if list(ModelsConfig.model_fields) != list(MODELS):  # one section per registry line, in order
    raise RuntimeError(
        f"config.ModelsConfig sections {list(ModelsConfig.model_fields)} differ from "
        f"hactvq.registry.MODELS {list(MODELS)}"
    )


def model_name_of(section: BaseModel) -> str:
    """The registry name of a `models.<name>` section object (each class serves one model)."""
    for name, field in ModelsConfig.model_fields.items():
        if type(section) is field.annotation:
            return name
    raise TypeError(f"{type(section).__name__} is not a section of ModelsConfig")


class ObsSpec(Section):
    """A dataset's observations and actions, as every network is built for them.

    Not a params section: `hactvq.experiment.common.obs_spec` derives it from a store (the
    dimensions) and `sim` (the cameras), and a model file records it.
    """

    obs_type: Literal["state", "image"] = Field(description="state or image observations")
    state_dim: Annotated[int, Field(gt=0)] = Field(description="qpos dimension")
    env_state_dim: Annotated[int, Field(ge=0)] = Field(description="env_state dimension")
    action_dim: Annotated[int, Field(gt=0)] = Field(description="action dimension")
    cameras: list[str] = Field(description="the cameras the network sees (image mode)")
    image_hw: Annotated[list[Pixels], Field(min_length=2, max_length=2)] | None = Field(
        description="(height, width) of every camera image; null in state mode"
    )

    def state_dims(self, qpos: bool) -> dict[str, int]:
        """The normalized state inputs: qpos (if seen) and, in state mode, env_state."""
        dims = {"qpos": self.state_dim} if qpos else {}
        if self.obs_type == "state":
            dims["env_state"] = self.env_state_dim
        return dims


class HighConfig(Section):
    """The high level: TO-Transformer (hact_vq) or the regressor (hact)."""

    d_model: Width = Field(description="transformer width")
    n_heads: Layers = Field(description="attention heads; they must divide d_model")
    dim_feedforward: Width = Field(description="feed-forward width of every transformer layer")
    n_encoder_layers: Layers = Field(description="layers of the observation encoder")
    n_decoder_layers: Layers = Field(
        description="layers of the causal decoder over (h, z, time) (TO-Transformer only)"
    )
    dropout: Fraction = Field(description="dropout of every transformer layer")
    image_encoder: Literal["shared", "own"] = Field(
        description="image mode: shared: the high level reads its GC-ACT's frozen image "
        "features (computed once per frame by encode_codes, and once per control step at "
        "inference), so train_to runs no CNN; own: a ResNet-18 of its own (policy.backbone), "
        "trained on the images (the paper)"
    )
    style_ce_weight: Annotated[float, Field(ge=0)] = Field(
        description="c3: weight of the style-code cross-entropy in the TO loss (Sec. IV-B)"
    )
    time_weight: Annotated[float, Field(ge=0)] = Field(
        description="c4: weight of the time-bin cross-entropy in the TO loss (Sec. IV-B)"
    )

    @model_validator(mode="after")
    def _heads(self) -> HighConfig:
        _check_heads(self.d_model, self.n_heads, "high")
        return self


class TrainConfig(Section):
    """One training loop for both levels (sections train_gcact and train_to)."""

    steps: TrainSteps = Field(description="optimizer steps")
    batch_size: BatchSize = Field(description="samples per step, global: each rank draws its share")
    lr: LearningRate = Field(description=f"AdamW learning rate (at most {MAX_LR:g})")
    lr_schedule: Literal["constant", "cosine"] = Field(
        description="constant: lr at every step (ACT, the paper); cosine: lr decayed to 0 over "
        "the steps by a half cosine"
    )
    backbone_lr: LearningRate = Field(
        description="AdamW learning rate of the ResNet backbone (image mode)"
    )
    backbone_weights: str | None = Field(
        description="a local torchvision-layout ResNet-18 file that initializes the backbone "
        "(image mode), or null: random init (none can be downloaded)"
    )
    weight_decay: Annotated[float, Field(ge=0)] = Field(description="AdamW weight decay")
    grad_clip: PositiveFloat | None = Field(
        description="largest gradient norm, or null: no clipping"
    )
    val_fraction: Fraction = Field(
        description="fraction of the episodes held out for validation (seeded by the train seed)"
    )
    sampling: Literal["frame", "episode"] = Field(
        description="frame: uniform over frames; episode: an episode uniformly, then a frame"
    )
    log_every: TrainSteps = Field(description="steps between logs of the training metrics")
    val_every: TrainSteps = Field(description="steps between validation passes")
    val_batches: Samples = Field(
        description="batches of fixed validation samples per validation pass"
    )
    ckpt_every: TrainSteps = Field(description="steps between resumable checkpoints")
    keep: Literal["last", "best_val"] = Field(
        description="the finished model's weights: the last step's, or those of the validation "
        "pass with the least loss"
    )
    compile: bool = Field(description="wrap the model in torch.compile")
    precision: Literal["fp32", "bf16", "auto"] = Field(
        description="training steps' matmuls and convolutions: fp32; bf16 (autocast; losses, VQ "
        "distances, norms and weights stay fp32); auto: bf16 for a CNN on a CPU with native bf16"
    )

    @model_validator(mode="after")
    def _best_needs_validation(self) -> TrainConfig:
        if self.keep == "best_val" and self.val_fraction == 0:
            raise ValueError("keep=best_val needs validation episodes (val_fraction > 0)")
        return self


class LowTrainConfig(TrainConfig):
    """The low level's training (train_gcact), whose budget may differ by task."""

    task_steps: dict[Task, TrainSteps] = Field(
        description="optimizer steps for the tasks named here, `steps` for the others ({}: "
        "`steps` everywhere); a study's per-task budget, the same for every model of a task"
    )

    def for_task(self, task: str) -> TrainConfig:
        """This section as the plain training config of `task`: its steps, the rest shared."""
        by_task: dict[str, int] = dict(self.task_steps)
        fields = self.model_dump(exclude={"task_steps"})
        return TrainConfig.model_validate({**fields, "steps": by_task.get(task, self.steps)})


class EncodeConfig(Section):
    """The frozen low-level encoders' codes of every training frame (hierarchical models)."""

    batch_size: BatchSize = Field(description="frames per forward pass")


# --------------------------------------------------------------------------- evaluation


class EvaluateConfig(Section):
    episodes: Episodes = Field(description="rollouts per (task, dist, variant)")
    seed: Seed = Field(
        description="report seeds: the pipeline rolls out seeds [seed, seed + episodes), on "
        "which no setting may be chosen; disjoint from the tuning and the demonstrations' seeds"
    )
    tuning_seed: Seed = Field(
        description="tuning seeds: [tuning_seed, tuning_seed + episodes), where settings are "
        "chosen (`hactvq eval`'s default); disjoint from the report and the demonstrations' seeds"
    )
    max_steps: ControlSteps = Field(
        description="horizon in control steps: at least the slowest demonstration"
    )
    post_success_steps: Annotated[int, Field(ge=0, le=MAX_CONTROL_STEPS)] = Field(
        description="steps still run after the first success (more until a strict hold)"
    )
    success_hold: Annotated[int, Field(ge=1, le=MAX_CONTROL_STEPS)] = Field(
        description="strict success: reward 4 held this many consecutive control steps (a "
        "rollout runs on until it is seen or max_steps); 1: the paper's success, 4 reached once"
    )
    batch_size: Episodes = Field(
        description="episodes rolled out together, with one batched policy forward per control "
        "step for all that still run; 1: one episode at a time"
    )
    vector_env: Literal["async", "sync"] = Field(
        description="where a batch's simulators run: async, each in a subprocess (gymnasium's "
        "AsyncVectorEnv); sync, one after another in the evaluating process (SyncVectorEnv)"
    )
    torch_threads: Workers = Field(description="torch's intra-op CPU threads of the policy")
    n_action_steps: ControlSteps = Field(
        description="actions executed per query (1 with temporal ensembling)"
    )
    temporal_ensemble_coeff: Annotated[float, Field(ge=0)] | None = Field(
        description="ACT's m: chunks weighted exp(-m i), i = 0 the oldest; null: no ensembling"
    )
    n_samples: Samples = Field(description="N: the TO-Transformer's (h, z) samples per query")
    selection: Literal["floor", "relative", "risk"] = Field(
        description="which sampled (h, z) TO keeps (models/selection.py): floor, the least "
        "expected time among pairs at least min_pair_prob probable; relative, among pairs at "
        "least relative_floor x the most probable sample's probability; risk, the least "
        "expected time + risk_weight x ln(most probable / its probability)"
    )
    min_pair_prob: Fraction = Field(
        description="floor: TO keeps the least expected time among the sampled (h, z) whose "
        "probability p(h|s) p(z|s,h) is at least this (else the most probable); 0: the paper"
    )
    relative_floor: Fraction = Field(
        description="relative: only sampled pairs at least this fraction of the most probable "
        "sample's probability compete on time; 0: the paper"
    )
    risk_weight: Annotated[float, Field(ge=0, le=MAX_CONTROL_STEPS)] = Field(
        description="risk: control steps a pair's expected time is charged per nat of "
        "improbability against the most probable sample; 0: the paper"
    )
    code_period: ControlSteps = Field(
        description="control steps a chosen (h, z) is held before the high level chooses "
        "again; 1: at every query (the paper)"
    )
    ensemble_same_code: bool = Field(
        description="temporal ensembling averages only chunks predicted under the current "
        "(h, z); false: every chunk (the paper)"
    )
    video_camera: str = Field(description="camera of the rollout videos")

    @model_validator(mode="after")
    def _ensemble(self) -> EvaluateConfig:
        if self.temporal_ensemble_coeff is not None and self.n_action_steps != 1:
            raise ValueError(
                f"evaluate.temporal_ensemble_coeff={self.temporal_ensemble_coeff} needs "
                f"evaluate.n_action_steps=1, got {self.n_action_steps}"
            )
        return self


class ReportConfig(Section):
    """reports/README.md: Table I and Fig. 3-5, paired comparisons, from the artifacts only."""

    tsne_points: Annotated[int, Field(ge=4, le=100_000)] = Field(
        description="frames per t-SNE panel (Fig. 4); the bound keeps t-SNE to minutes"
    )
    bootstrap_resamples: Annotated[int, Field(ge=100, le=1_000_000)] = Field(
        description="bootstrap resamples of the rollout seeds behind each paired comparison's "
        "95% interval"
    )
    bootstrap_seed: Seed = Field(
        description="seed of the bootstrap's generator: the same report on every rerun"
    )
    bootstrap_method: Literal["percentile", "basic", "BCa"] = Field(
        description="scipy.stats.bootstrap's interval method (BCa: bias-corrected and accelerated)"
    )


# --------------------------------------------------------------------------- root


class Params(Section):
    experiment: ExperimentConfig = Field(
        description="the sweep (DVC matrix: tasks x dists x models x train_seeds) and device"
    )
    tracking: TrackingConfig = Field(description="MLflow logging (a change reruns no stage)")
    executor: ExecutorConfig = Field(
        description="where `hactvq study run` runs each dataset, and each job's resources "
        "(a change reruns no stage)"
    )
    sim: SimConfig = Field(description="the simulator: observations, cameras, rendering")
    speed_dists: dict[str, SpeedDist] = Field(
        min_length=1,
        description="named distributions of the expert's speed factor v, each by its kind",
    )
    generate_demos: GenerateDemosConfig = Field(
        description="the scripted experts' demonstrations, one dataset per (task, dist)"
    )
    label_time: LabelTimeConfig = Field(
        description="time labels (Sec. IV-C): T_i, the steps left in the episode, binned"
    )
    policy: PolicyConfig = Field(
        description="what every low-level model shares (ACT, ACT-Vq, HACT, HACT-Vq's GC-ACT)"
    )
    models: ModelsConfig = Field(description="what sets each low-level model apart")
    high: HighConfig = Field(
        description="the high level: TO-Transformer (hact_vq) or the regressor (hact)"
    )
    train_gcact: LowTrainConfig = Field(
        description="training of the low level (GC-ACT, or an ACT baseline)"
    )
    encode_codes: EncodeConfig = Field(
        description="the frozen low-level encoders' codes of every training frame"
    )
    train_to: TrainConfig = Field(
        description="training of the high level (TO-Transformer or regressor)"
    )
    evaluate: EvaluateConfig = Field(description="seeded closed-loop rollouts of every variant")
    report: ReportConfig = Field(
        description="the report: Table I, Fig. 3-5 and the paired comparisons"
    )

    @model_validator(mode="after")
    def _cross_checks(self) -> Params:
        if self.evaluate.n_action_steps > self.policy.chunk_size:
            raise ValueError(
                f"evaluate.n_action_steps={self.evaluate.n_action_steps} exceeds "
                f"policy.chunk_size={self.policy.chunk_size}"
            )
        gen = self.generate_demos
        missing = [t for t in self.experiment.tasks if t not in gen.n_episodes]
        if missing:
            raise ValueError(f"generate_demos.n_episodes has no count for the tasks {missing}")
        self._check_seed_ranges()
        unknown = [d for d in self.experiment.dists if d not in self.speed_dists]
        if unknown:
            raise ValueError(
                f"experiment.dists names {unknown} not defined in speed_dists "
                f"(defined: {sorted(self.speed_dists)})"
            )
        self._check_cameras()
        self._check_episode_fits()
        self._check_crop()
        self._check_backbone_weights()
        self._check_datasets()
        return self

    def seed_ranges(self) -> dict[str, range]:
        """The three named seed ranges: the demonstrations' (every attempt the experts may
        make), the tuning seeds and the report seeds (evaluate.*)."""
        gen, ev = self.generate_demos, self.evaluate
        most = max(gen.n_episodes.values())
        return {
            "demonstration": range(gen.seed, gen.seed + math.ceil(gen.max_attempts_factor * most)),
            "tuning": range(ev.tuning_seed, ev.tuning_seed + ev.episodes),
            "report": range(ev.seed, ev.seed + ev.episodes),
        }

    def _check_seed_ranges(self) -> None:
        """Rollouts are on unseen object poses, and no setting is chosen on the seeds that
        report it: the three ranges are pairwise disjoint."""
        r = self.seed_ranges()
        field = {"tuning": "evaluate.tuning_seed", "report": "evaluate.seed"}
        for a, b in (
            ("tuning", "demonstration"),
            ("report", "demonstration"),
            ("tuning", "report"),
        ):
            if r[a].start < r[b].stop and r[b].start < r[a].stop:
                other = f" ({field[b]})" if b in field else ""
                raise ValueError(
                    f"{field[a]}={r[a].start}: the {a} seeds [{r[a].start}, {r[a].stop}) "
                    f"overlap the {b} seeds [{r[b].start}, {r[b].stop}){other}"
                )

    def _check_backbone_weights(self) -> None:
        for name in ("train_gcact", "train_to"):
            if self.sim.obs_type == "state" and getattr(self, name).backbone_weights is not None:
                raise ValueError(
                    f"{name}.backbone_weights: sim.obs_type=state has no image "
                    "backbone to load (null, or sim.obs_type=image)"
                )
        shared = self.sim.obs_type == "image" and self.high.image_encoder == "shared"
        if shared and self.train_to.backbone_weights is not None:
            raise ValueError(
                "train_to.backbone_weights: with high.image_encoder=shared the high level reads "
                "the GC-ACT's image features and has no backbone to load (null, or own)"
            )

    def _check_crop(self) -> None:
        aug, sim = self.policy.augment, self.sim
        if aug.kind == "crop" and sim.obs_type == "image":
            sides = [round(aug.crop_fraction * n) for n in (sim.image_height, sim.image_width)]
            if min(sides) < 1:
                raise ValueError(
                    f"policy.augment.crop_fraction={aug.crop_fraction} crops the "
                    f"{sim.image_height}x{sim.image_width} images to nothing"
                )

    def _check_cameras(self) -> None:
        # In state mode too: a switch to images should not be the first to find a typo.
        for task in self.experiment.tasks:
            known = TASK_REGISTRY[task].cameras
            wrong = [c for c in self.sim.cameras if c not in known]
            where = f"the {task} scene (cameras: {', '.join(known)})"
            if wrong:
                raise ValueError(f"sim.cameras names {wrong}, not cameras of {where}")
            if self.evaluate.video_camera not in known:
                raise ValueError(
                    f"evaluate.video_camera={self.evaluate.video_camera!r} is not a camera of "
                    f"{where}"
                )

    def _check_episode_fits(self) -> None:
        # A chunk longer than an episode runs past its end from the first frame on, and a
        # subgoal beyond the end would be clamped to the last frame, silently.
        length, task, dist = min(
            (
                (self._shortest_episode(t, d), t, d)
                for t in self.experiment.tasks
                for d in self.experiment.dists
            ),
            key=lambda x: x[0],
        )
        shortest = (
            f"the shortest {task} episode at speed {self.speed_dists[dist].fastest} "
            f"of speed_dists.{dist} ({length} steps)"
        )
        chunk, offset = self.policy.chunk_size, self.policy.subgoal_offset
        if chunk > length:
            raise ValueError(f"policy.chunk_size={chunk} is longer than {shortest}")
        if offset >= length:
            raise ValueError(f"policy.subgoal_offset={offset} must be shorter than {shortest}")

    def _shortest_episode(self, task: str, dist: str) -> int:
        """Control steps of an expert episode of `task` at the fastest speed of `dist`."""
        base = TASK_REGISTRY[task].base_episode_len
        return episode_length(base, self.speed_dists[dist].fastest, self.sim.hold_steps)

    def longest_episode(self, task: str, dist: str) -> int:
        """Control steps of an expert episode of `task` at the slowest speed of `dist`: the
        longest demonstration there can be (the expert's length is a function of its speed)."""
        base = TASK_REGISTRY[task].base_episode_len
        return episode_length(base, self.speed_dists[dist].slowest, self.sim.hold_steps)

    def _check_datasets(self) -> None:
        """What each dataset's size decides, known before any demo exists: every training
        keeps an episode out of validation, and a batch is not larger than the frames it
        samples from (1e5 for 1e3 would run for minutes towards tens of GB before step 1)."""
        for task in self.experiment.tasks:
            n = self.generate_demos.n_episodes[task]
            for dist in self.experiment.dists:
                for name in ("train_gcact", "train_to"):
                    self._check_split(name, task, n, self.longest_episode(task, dist))

    def _check_split(self, name: str, task: str, n_episodes: int, longest: int) -> None:
        cfg: TrainConfig = getattr(self, name)
        n_train = n_episodes - n_val_episodes(n_episodes, cfg.val_fraction)
        if n_train < 1:
            raise ValueError(
                f"{name}.val_fraction={cfg.val_fraction} leaves no training episode of the "
                f"{n_episodes} of generate_demos.n_episodes.{task}"
            )
        if cfg.batch_size > n_train * longest:
            raise ValueError(
                f"{name}.batch_size={cfg.batch_size} exceeds the training frames of {task} "
                f"({n_train} episodes of at most {longest} steps: {n_train * longest})"
            )


def n_val_episodes(n_episodes: int, val_fraction: float) -> int:
    """Validation episodes of a dataset of `n_episodes`: none at 0, else at least one
    (`hactvq.data.dataset.split_episodes`)."""
    return max(1, round(n_episodes * val_fraction)) if val_fraction > 0 else 0


def section_at(p: Params, dotted: str) -> BaseModel:
    """The validated section at `dotted` ("policy.backbone", "models.hact_vq")."""
    node: Any = p
    for part in dotted.split("."):
        node = getattr(node, part)
    if not isinstance(node, BaseModel):
        raise TypeError(f"params.{dotted} is a value, not a section")
    return node


def section_type(dotted: str) -> type[BaseModel]:
    """The class of the section at `dotted`, read from the schema (no params needed)."""
    node: Any = Params
    for part in dotted.split("."):
        field = node.model_fields.get(part) if isinstance(node, type) else None
        if field is None or not (
            isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel)
        ):
            raise KeyError(f"params has no section {dotted!r}")
        node = field.annotation
    return node


# --------------------------------------------------------------------------- loading


def load_params(path: str | Path = "params.yaml", overrides: list[str] | None = None) -> Params:
    """Read, override (Hydra grammar: `a.b=1`) and validate a params file.

    Raises ConfigError with a one-line message naming the file and the offending key.
    """
    raw = load_raw(path, overrides)
    return validate(raw, source=str(path))


def load_raw(path: str | Path, overrides: list[str] | None = None) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such params file")
    if overrides:
        raw = _compose(path.parent.resolve(), path.stem, overrides, source=str(path))
    else:
        try:
            raw = OmegaConf.to_container(OmegaConf.load(path), resolve=True, throw_on_missing=True)
        except Exception as e:  # yaml and omegaconf raise many types; all mean "unreadable"
            raise ConfigError(f"{path}: cannot parse: {one_line(e)}") from e
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: top level must be a mapping of sections")
    return raw


def compose_profile(profile: str, conf_dir: str | Path = "conf") -> dict[str, Any]:
    """Compose a preset of `conf/` (smoke, default, paper) into a plain params dict."""
    conf_dir = Path(conf_dir).resolve()
    if not (conf_dir / f"{profile}.yaml").is_file():
        known = sorted(p.stem for p in conf_dir.glob("*.yaml") if not p.stem.startswith("_"))
        raise ConfigError(f"unknown profile {profile!r} in {conf_dir} (known: {known})")
    return _compose(conf_dir, profile, [], source=str(conf_dir / f"{profile}.yaml"))


def _compose(config_dir: Path, name: str, overrides: list[str], source: str) -> dict[str, Any]:
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    try:
        with initialize_config_dir(config_dir=str(config_dir), version_base="1.3"):
            cfg = compose(config_name=name, overrides=overrides)
        raw = OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)
    except (HydraException, OmegaConfBaseException) as e:
        raise ConfigError(f"{source}: {one_line(e)}") from e
    assert isinstance(raw, dict)
    raw.pop("hydra", None)
    return raw


def preflight(p: Params, source: str = "params.yaml") -> None:
    """What the pipeline needs beyond a valid params file, checked before any stage works
    (`hactvq config check`, every stage's start): a horizon that covers the slowest
    demonstration there can be, so that `evaluate` does not refuse it after every training
    (a rule of the pipeline's comparison with the demos, not of the schema: `hactvq eval
    --policy` may roll out shorter), and a GPU for `experiment.device: cuda` (torch is
    imported only then)."""
    for task in p.experiment.tasks:
        for dist in p.experiment.dists:
            longest = p.longest_episode(task, dist)
            if p.evaluate.max_steps < longest:
                raise ConfigError(
                    f"{source}: evaluate.max_steps={p.evaluate.max_steps} is shorter than the "
                    f"slowest demonstration ({longest} steps: {task} at speed "
                    f"{p.speed_dists[dist].slowest} of speed_dists.{dist})"
                )
    if p.experiment.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(
                f"{source}: experiment.device: cuda, but torch {torch.__version__} "
                "sees no GPU on this machine (auto: the GPU if there is one)"
            )


def validate(raw: dict[str, Any], source: str = "params.yaml") -> Params:
    try:
        return Params.model_validate(raw)
    except ValidationError as e:
        raise ConfigError(f"{source}: {format_validation_error(e)}") from e


def format_validation_error(e: ValidationError) -> str:
    """`sim.cameras: Input should be a valid list (got 'top')` joined on one line."""
    parts = []
    for err in e.errors():
        loc = ".".join(str(p) for p in _drop_union_tag(err["loc"]))
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            parts.append(f"{loc}: unknown key")
        elif err["type"] == "missing":
            parts.append(f"{loc}: missing key")
        else:
            got = err.get("input")
            shown = "" if isinstance(got, dict | list) else f" (got {got!r})"
            parts.append(f"{loc}: {msg}{shown}" if loc else f"{msg}{shown}")
    return "; ".join(parts)


def _drop_union_tag(loc: tuple[Any, ...]) -> tuple[Any, ...]:
    # The speed-distribution union adds its tag after the dict key: speed_dists.<name>.<kind>.low.
    if len(loc) > 2 and loc[0] == "speed_dists" and loc[2] in SPEED_KINDS:
        return (*loc[:2], *loc[3:])
    return loc


def dump_params(raw: dict[str, Any], path: str | Path, header: str = "") -> None:
    """Write a params dict as YAML (after a comment header), fully resolved, atomically."""
    with atomic_path(path) as tmp:
        Path(tmp).write_text(header + dumps_params(raw))


DUMP_WIDTH = 100  # the longest line of a dumped params file, comments included


def dumps_params(raw: dict[str, Any]) -> str:
    """A params dict as YAML, every known key under its field's description as `# ...` lines.

    Values are written exactly as `yaml.dump(raw, Dumper=_ParamsDumper)` writes them, one key at
    a time, so the text loads to `raw` whatever the comments. The descriptions come from the
    models below (a `speed_dists` entry from the class its `kind` picks); keys the models do
    not know get no comment. Top-level sections are set apart by a blank line.
    """
    if not raw:
        return _dump(raw, DUMP_WIDTH)
    return "".join(_dump_mapping(raw, Params, 0))


def _dump(value: Any, width: int) -> str:
    return yaml.dump(value, Dumper=_ParamsDumper, sort_keys=False, width=width)


def _dump_mapping(mapping: dict[Any, Any], schema: Any, indent: int) -> list[str]:
    """Lines of a block mapping at `indent`; `schema` is the model or type describing it."""
    pad, out = " " * indent, []
    for i, (key, value) in enumerate(mapping.items()):
        if indent == 0 and i:
            out.append("\n")
        description, child = _describe(schema, mapping, key)
        out.extend(_comment(description, indent))
        head = _dump({key: None}, DUMP_WIDTH - indent).removesuffix(" null\n")
        if isinstance(value, dict) and value and head.endswith(":") and "\n" not in head:
            out.append(f"{pad}{head}\n")  # `key:`, then the nested block
            out.extend(_dump_mapping(value, child, indent + 2))
        else:
            text = _dump({key: value}, DUMP_WIDTH - indent)
            out.extend(f"{pad}{line}\n" for line in text.splitlines())
    return out


def _describe(schema: Any, mapping: dict[Any, Any], key: Any) -> tuple[str | None, Any]:
    """(description of `key`, the schema of its value) under `schema`; (None, None): unknown."""
    schema = _pick_member(schema, mapping)
    if isinstance(schema, type) and issubclass(schema, BaseModel):
        field = schema.model_fields.get(key) if isinstance(key, str) else None
        return (field.description, field.annotation) if field is not None else (None, None)
    if get_origin(schema) is dict:  # named entries, e.g. speed_dists: no description of its own
        return None, get_args(schema)[1]
    return None, None


def _pick_member(schema: Any, mapping: dict[Any, Any]) -> Any:
    """The model of a discriminated union that `mapping` is (by its tag), else `schema`."""
    if get_origin(schema) is not Annotated:
        return schema
    inner, *meta = get_args(schema)
    tags = [m.discriminator for m in meta if isinstance(getattr(m, "discriminator", None), str)]
    if not tags:
        return inner
    for member in get_args(inner):
        field = getattr(member, "model_fields", {}).get(tags[0])
        if field is not None and mapping.get(tags[0]) in get_args(field.annotation):
            return member
    return None  # an unknown tag: no descriptions


def _comment(description: str | None, indent: int) -> list[str]:
    if not description:
        return []
    pad = " " * indent
    lines = textwrap.wrap(
        description, DUMP_WIDTH - indent - 2, break_long_words=False, break_on_hyphens=False
    )
    return [f"{pad}# {line}\n" for line in lines]


class _ParamsDumper(yaml.SafeDumper):
    """Sections in block style, lists of scalars inline, floats never in exponent notation."""


def _float(dumper: yaml.SafeDumper, value: float) -> yaml.ScalarNode:
    if math.isfinite(value):
        text = repr(value)
        if "e" in text or "E" in text:
            text = f"{value:.20f}".rstrip("0")
            text = text + "0" if text.endswith(".") else text
        return dumper.represent_scalar("tag:yaml.org,2002:float", text)
    return dumper.represent_float(value)


def _list(dumper: yaml.SafeDumper, value: list[Any]) -> yaml.SequenceNode:
    flow = all(not isinstance(v, dict | list) for v in value)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", value, flow_style=flow)


_ParamsDumper.add_representer(float, _float)
_ParamsDumper.add_representer(list, _list)


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{'a': {'b': 1}} -> {'a.b': 1}, for logging params to MLflow."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, f"{key}."))
        else:
            out[key] = v
    return out
