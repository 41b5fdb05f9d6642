"""Validated experiment settings: pydantic models mirroring `params.yaml`, one per section.

`params.yaml` is the single source of truth. Every model forbids unknown keys and has no
defaults for experiment settings, so a typo or a missing key stops a stage before it writes
anything, with a one-line message that names the key (`ConfigError`). Types are strict (no
`true` or `"4"` or `4.0` for an int; a float takes an int), floats are finite, counts have upper
bounds, and the root checks the settings against the tasks' scenes (`hactvq.task_registry`).

Loading goes through Hydra's compose API (never `@hydra.main`, which litters `outputs/`), so
a stage can be run by hand with overrides: `python stages/train_gcact.py train_gcact.steps=10`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from omegaconf import OmegaConf
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from hactvq.io import atomic_path, one_line
from hactvq.task_registry import TASK_REGISTRY, episode_length

HIERARCHICAL_MODELS = ("hact", "hact_vq")  # the ones with a high level (encode_codes, train_to)

Task = Literal["transfer_cube", "insertion", "cube_stack", "cube_drop"]
ModelName = Literal["act", "act_vq", "hact", "hact_vq"]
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


class ConfigError(ValueError):
    """A params file that is unreadable or invalid. Its message is one line naming the key."""


class Section(BaseModel):
    # strict: YAML's `true` is not 1 and `"4"` or `1e9` (a float to OmegaConf) is not an int.
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


# --------------------------------------------------------------------------- experiment


class ExperimentConfig(Section):
    """The sweep: DVC `matrix` stages expand these lists.

    `high_models` (train_to) and `argmax_models` (evaluate_argmax: HACT-Vq w/o TO) are spelled
    out because DVC cannot filter a list; they are checked against `models`.
    """

    name: str = Field(min_length=1)  # MLflow experiment name
    seed: Seed
    device: Literal["auto", "cpu", "cuda"]
    torch_threads: Workers
    tasks: list[Task] = Field(min_length=1)
    dists: list[str] = Field(min_length=1)  # keys of `speed_dists`
    models: list[ModelName] = Field(min_length=1)
    high_models: list[Literal["hact", "hact_vq"]]
    argmax_models: list[Literal["hact_vq"]]

    @model_validator(mode="after")
    def _model_lists(self) -> ExperimentConfig:
        for name in ("tasks", "dists", "models"):
            values = getattr(self, name)
            if len(set(values)) != len(values):
                raise ValueError(f"experiment.{name} has duplicates: {values}")
        hier = [m for m in self.models if m in HIERARCHICAL_MODELS]
        if self.high_models != hier:
            raise ValueError(
                f"experiment.high_models must list the hierarchical models of experiment.models "
                f"in order: {hier}, got {self.high_models}"
            )
        stray = [m for m in self.argmax_models if m not in self.models]
        if stray:
            raise ValueError(f"experiment.argmax_models {stray} are not in experiment.models")
        return self


class TrackingConfig(Section):
    enabled: bool
    n_videos: Annotated[int, Field(ge=0, le=MAX_EPISODES)]  # rollouts per evaluation as mp4


# --------------------------------------------------------------------------- simulation


class RenderConfig(Section):
    # Shadows and multisampling cost ~10x on a CPU rasteriser; demos and rollouts must agree.
    shadows: bool
    # MSAA samples of the offscreen buffer (0: off); GL drivers offer at most 8 to 32.
    multisamples: Annotated[int, Field(ge=0, le=32)]


class SimConfig(Section):
    obs_type: Literal["state", "image"]
    cameras: list[str]  # Params checks them against the tasks' scenes, in either obs_type
    image_height: Pixels
    image_width: Pixels
    render: RenderConfig
    # steps the expert holds still after its plan ends
    hold_steps: Annotated[int, Field(ge=0, le=MAX_CONTROL_STEPS)]

    @model_validator(mode="after")
    def _cameras_for_images(self) -> SimConfig:
        if self.obs_type == "image" and not self.cameras:
            raise ValueError("sim.cameras must name at least one camera when sim.obs_type=image")
        if len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"sim.cameras has duplicates: {self.cameras}")
        return self


class ConstSpeed(Section):
    kind: Literal["const"]
    speed: PositiveFloat

    @property
    def fastest(self) -> float:
        """The highest speed drawn: it gives the shortest episode."""
        return self.speed


class UniformSpeed(Section):
    kind: Literal["uniform"]
    low: PositiveFloat
    high: PositiveFloat

    @property
    def fastest(self) -> float:
        return self.high

    @model_validator(mode="after")
    def _range(self) -> UniformSpeed:
        _check_range(self.low, self.high)
        return self


class NormalSpeed(Section):
    """Truncated normal on [low, high]."""

    kind: Literal["normal"]
    mean: PositiveFloat
    std: PositiveFloat
    low: PositiveFloat
    high: PositiveFloat

    @property
    def fastest(self) -> float:
        return self.high

    @model_validator(mode="after")
    def _range(self) -> NormalSpeed:
        _check_range(self.low, self.high)
        if not self.low <= self.mean <= self.high:
            raise ValueError(f"mean={self.mean} is outside [low={self.low}, high={self.high}]")
        return self


class SpeedMode(Section):
    mean: PositiveFloat
    std: PositiveFloat


class BimodalSpeed(Section):
    """A fast and a slow operator population: a mixture of truncated normals on [low, high]."""

    kind: Literal["bimodal"]
    low: PositiveFloat
    high: PositiveFloat
    fast: SpeedMode
    slow: SpeedMode
    weights: Annotated[list[Annotated[float, Field(ge=0)]], Field(min_length=2, max_length=2)]

    @property
    def fastest(self) -> float:
        return self.high

    @model_validator(mode="after")
    def _range(self) -> BimodalSpeed:
        _check_range(self.low, self.high)
        if not math.isclose(sum(self.weights), 1.0, abs_tol=1e-6):
            raise ValueError(f"weights (fast, slow) must sum to 1, got {self.weights}")
        if self.fast.mean <= self.slow.mean:
            raise ValueError(
                f"fast.mean={self.fast.mean} must exceed slow.mean={self.slow.mean}"
            )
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
    n_episodes: Episodes
    seed: Seed  # episode e is seeded seed + e, so datasets of different sizes share a prefix
    # give up after factor * n_episodes attempts; beyond 100 the expert is broken, not unlucky
    max_attempts_factor: Annotated[float, Field(gt=0, le=100)]
    n_workers: Workers


class LabelTimeConfig(Section):
    bin_size: ControlSteps  # steps per time-cost bin
    # T_i beyond n_bins * bin_size falls into the last bin; one logit per bin
    n_bins: Annotated[int, Field(gt=0, le=MAX_CONTROL_STEPS)]


# --------------------------------------------------------------------------- models


class PolicyConfig(Section):
    """What every low-level model (ACT, ACT-Vq, HACT, HACT-Vq's GC-ACT) shares."""

    chunk_size: ControlSteps  # k; Params checks it against the shortest episode
    subgoal_offset: ControlSteps  # j - i: s_j is this many steps ahead of s_i (idem)
    d_model: Width
    n_heads: Layers
    dim_feedforward: Width
    n_encoder_layers: Layers
    n_decoder_layers: Layers
    n_latent_encoder_layers: Layers  # phi_h, phi_z, ACT's CVAE encoder
    dropout: Fraction
    backbone_widths: Annotated[list[Width], Field(min_length=4, max_length=4)]
    backbone_norm: Literal["batch", "group"]
    backbone_weights: str | None  # a local torchvision-layout ResNet-18 file, or null

    @model_validator(mode="after")
    def _heads(self) -> PolicyConfig:
        _check_heads(self.d_model, self.n_heads, "policy")
        return self


def _check_heads(d_model: int, n_heads: int, where: str) -> None:
    if d_model % n_heads:
        raise ValueError(f"{where}.d_model={d_model} is not divisible by n_heads={n_heads}")


class ActConfig(Section):
    latent_dim: Width
    kl_weight: Annotated[float, Field(ge=0)]


class VQStyleConfig(Section):
    """ACT-Vq: ACT with a vector-quantized style."""

    n_style_codes: Codes  # m
    style_code_dim: Width
    style_weight: Annotated[float, Field(ge=0)]
    commitment_weight: Annotated[float, Field(ge=0)]  # beta of eq. 3
    revive_dead_codes: bool
    dead_code_window: TrainSteps


class HactConfig(Section):
    """HACT: GC-ACT with continuous subgoal and style (no VQ)."""

    subgoal_code_dim: Width
    style_code_dim: Width
    kl_weight: Annotated[float, Field(ge=0)]


class HactVqConfig(Section):
    """HACT-Vq's GC-ACT: the subgoal and style codebooks (eqs. 2-7)."""

    n_subgoal_codes: Codes  # n
    n_style_codes: Codes  # m
    subgoal_code_dim: Width
    style_code_dim: Width
    subgoal_weight: Annotated[float, Field(ge=0)]  # c1
    style_weight: Annotated[float, Field(ge=0)]  # c2
    commitment_weight: Annotated[float, Field(ge=0)]
    revive_dead_codes: bool
    dead_code_window: TrainSteps


class ModelsConfig(Section):
    act: ActConfig
    act_vq: VQStyleConfig
    hact: HactConfig
    hact_vq: HactVqConfig


class HighConfig(Section):
    """The high level: TO-Transformer (hact_vq) or the regressor (hact)."""

    d_model: Width
    n_heads: Layers
    dim_feedforward: Width
    n_encoder_layers: Layers
    n_decoder_layers: Layers
    dropout: Fraction
    style_ce_weight: Annotated[float, Field(ge=0)]  # c3
    time_weight: Annotated[float, Field(ge=0)]  # c4

    @model_validator(mode="after")
    def _heads(self) -> HighConfig:
        _check_heads(self.d_model, self.n_heads, "high")
        return self


class TrainConfig(Section):
    """One training loop for both levels (sections train_gcact and train_to)."""

    steps: TrainSteps
    batch_size: BatchSize
    lr: PositiveFloat
    backbone_lr: PositiveFloat
    weight_decay: Annotated[float, Field(ge=0)]
    grad_clip: PositiveFloat | None
    val_fraction: Fraction
    sampling: Literal["frame", "episode"]  # uniform over frames, or over episodes first
    log_every: TrainSteps
    val_every: TrainSteps
    val_batches: Samples
    ckpt_every: TrainSteps
    compile: bool


class EncodeConfig(Section):
    batch_size: BatchSize


# --------------------------------------------------------------------------- evaluation


class EvaluateConfig(Section):
    episodes: Episodes
    seed: Seed  # first rollout seed; must not overlap the demonstrations' seeds
    max_steps: ControlSteps  # horizon: at least the slowest demonstration
    post_success_steps: Annotated[int, Field(ge=0, le=MAX_CONTROL_STEPS)]
    n_workers: Workers
    n_action_steps: ControlSteps  # steps executed per query (1 with temporal ensembling)
    temporal_ensemble_coeff: Annotated[float, Field(ge=0)] | None  # m of exp(-m i), or null
    n_samples: Samples  # TO-Transformer's (h, z) samples per query
    video_camera: str  # Params checks it against the tasks' scenes

    @model_validator(mode="after")
    def _ensemble(self) -> EvaluateConfig:
        if self.temporal_ensemble_coeff is not None and self.n_action_steps != 1:
            raise ValueError(
                f"evaluate.temporal_ensemble_coeff={self.temporal_ensemble_coeff} needs "
                f"evaluate.n_action_steps=1, got {self.n_action_steps}"
            )
        return self


class ReportConfig(Section):
    # frames per t-SNE panel (Fig. 4); the bound keeps t-SNE's run time in minutes
    tsne_points: Annotated[int, Field(ge=4, le=100_000)]


# --------------------------------------------------------------------------- root


class Params(Section):
    experiment: ExperimentConfig
    tracking: TrackingConfig
    sim: SimConfig
    speed_dists: dict[str, SpeedDist] = Field(min_length=1)
    generate_demos: GenerateDemosConfig
    label_time: LabelTimeConfig
    policy: PolicyConfig
    models: ModelsConfig
    high: HighConfig
    train_gcact: TrainConfig
    encode_codes: EncodeConfig
    train_to: TrainConfig
    evaluate: EvaluateConfig
    report: ReportConfig

    @model_validator(mode="after")
    def _cross_checks(self) -> Params:
        if self.evaluate.n_action_steps > self.policy.chunk_size:
            raise ValueError(
                f"evaluate.n_action_steps={self.evaluate.n_action_steps} exceeds "
                f"policy.chunk_size={self.policy.chunk_size}"
            )
        gen = self.generate_demos
        last_demo_seed = gen.seed + math.ceil(gen.max_attempts_factor * gen.n_episodes)
        first, last = self.evaluate.seed, self.evaluate.seed + self.evaluate.episodes
        if first < last_demo_seed and gen.seed < last:
            raise ValueError(
                f"evaluate.seed={first} reuses demonstration seeds "
                f"[{gen.seed}, {last_demo_seed}): rollouts must be on unseen object poses"
            )
        unknown = [d for d in self.experiment.dists if d not in self.speed_dists]
        if unknown:
            raise ValueError(
                f"experiment.dists names {unknown} not defined in speed_dists "
                f"(defined: {sorted(self.speed_dists)})"
            )
        self._check_cameras()
        self._check_episode_fits()
        return self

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
            ((self._shortest_episode(t, d), t, d)
             for t in self.experiment.tasks for d in self.experiment.dists),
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


def dumps_params(raw: dict[str, Any]) -> str:
    return yaml.dump(raw, Dumper=_ParamsDumper, sort_keys=False, width=100)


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
