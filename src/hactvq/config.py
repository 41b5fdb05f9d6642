"""Validated experiment settings: pydantic models mirroring `params.yaml`, one per section.

`params.yaml` is the single source of truth. Every model forbids unknown keys and has no
defaults for experiment settings, so a typo or a missing key stops a stage before it writes
anything, with a one-line message that names the key (`ConfigError`).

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

HIERARCHICAL_MODELS = ("hact", "hact_vq")  # the ones with a high level (encode_codes, train_to)

Task = Literal["transfer_cube", "insertion", "cube_stack", "cube_drop"]
ModelName = Literal["act", "act_vq", "hact", "hact_vq"]
PositiveFloat = Annotated[float, Field(gt=0)]
PositiveInt = Annotated[int, Field(gt=0)]
NonNegInt = Annotated[int, Field(ge=0)]
Fraction = Annotated[float, Field(ge=0, lt=1)]


class ConfigError(ValueError):
    """A params file that is unreadable or invalid. Its message is one line naming the key."""


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# --------------------------------------------------------------------------- experiment


class ExperimentConfig(Section):
    """The sweep: DVC `matrix` stages expand these lists.

    `high_models` (train_to) and `argmax_models` (evaluate_argmax: HACT-Vq w/o TO) are spelled
    out because DVC cannot filter a list; they are checked against `models`.
    """

    name: str = Field(min_length=1)  # MLflow experiment name
    seed: int
    device: Literal["auto", "cpu", "cuda"]
    torch_threads: PositiveInt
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
    n_videos: NonNegInt  # rollouts per evaluation logged as mp4


# --------------------------------------------------------------------------- simulation


class RenderConfig(Section):
    # Shadows and multisampling cost ~10x on a CPU rasteriser; demos and rollouts must agree.
    shadows: bool
    multisamples: NonNegInt  # MSAA samples of the offscreen buffer (0: off)


class SimConfig(Section):
    obs_type: Literal["state", "image"]
    cameras: list[str]
    image_height: PositiveInt
    image_width: PositiveInt
    render: RenderConfig
    hold_steps: NonNegInt  # steps the expert holds still after its plan ends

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


class UniformSpeed(Section):
    kind: Literal["uniform"]
    low: PositiveFloat
    high: PositiveFloat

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
    n_episodes: PositiveInt
    seed: int  # episode e is seeded seed + e, so datasets of different sizes share a prefix
    max_attempts_factor: PositiveFloat  # give up after factor * n_episodes attempts
    n_workers: PositiveInt


class LabelTimeConfig(Section):
    bin_size: PositiveInt  # steps per time-cost bin
    n_bins: PositiveInt  # T_i beyond n_bins * bin_size falls into the last bin


# --------------------------------------------------------------------------- models


class PolicyConfig(Section):
    """What every low-level model (ACT, ACT-Vq, HACT, HACT-Vq's GC-ACT) shares."""

    chunk_size: PositiveInt  # k
    subgoal_offset: PositiveInt  # j - i: s_j is this many steps ahead of s_i
    d_model: PositiveInt
    n_heads: PositiveInt
    dim_feedforward: PositiveInt
    n_encoder_layers: PositiveInt
    n_decoder_layers: PositiveInt
    n_latent_encoder_layers: PositiveInt  # phi_h, phi_z, ACT's CVAE encoder
    dropout: Fraction
    backbone_widths: Annotated[list[PositiveInt], Field(min_length=4, max_length=4)]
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
    latent_dim: PositiveInt
    kl_weight: Annotated[float, Field(ge=0)]


class VQStyleConfig(Section):
    """ACT-Vq: ACT with a vector-quantized style."""

    n_style_codes: PositiveInt  # m
    style_code_dim: PositiveInt
    style_weight: Annotated[float, Field(ge=0)]
    commitment_weight: Annotated[float, Field(ge=0)]  # beta of eq. 3
    revive_dead_codes: bool
    dead_code_window: PositiveInt


class HactConfig(Section):
    """HACT: GC-ACT with continuous subgoal and style (no VQ)."""

    subgoal_code_dim: PositiveInt
    style_code_dim: PositiveInt
    kl_weight: Annotated[float, Field(ge=0)]


class HactVqConfig(Section):
    """HACT-Vq's GC-ACT: the subgoal and style codebooks (eqs. 2-7)."""

    n_subgoal_codes: PositiveInt  # n
    n_style_codes: PositiveInt  # m
    subgoal_code_dim: PositiveInt
    style_code_dim: PositiveInt
    subgoal_weight: Annotated[float, Field(ge=0)]  # c1
    style_weight: Annotated[float, Field(ge=0)]  # c2
    commitment_weight: Annotated[float, Field(ge=0)]
    revive_dead_codes: bool
    dead_code_window: PositiveInt


class ModelsConfig(Section):
    act: ActConfig
    act_vq: VQStyleConfig
    hact: HactConfig
    hact_vq: HactVqConfig


class HighConfig(Section):
    """The high level: TO-Transformer (hact_vq) or the regressor (hact)."""

    d_model: PositiveInt
    n_heads: PositiveInt
    dim_feedforward: PositiveInt
    n_encoder_layers: PositiveInt
    n_decoder_layers: PositiveInt
    dropout: Fraction
    style_ce_weight: Annotated[float, Field(ge=0)]  # c3
    time_weight: Annotated[float, Field(ge=0)]  # c4

    @model_validator(mode="after")
    def _heads(self) -> HighConfig:
        _check_heads(self.d_model, self.n_heads, "high")
        return self


class TrainConfig(Section):
    """One training loop for both levels (sections train_gcact and train_to)."""

    steps: PositiveInt
    batch_size: PositiveInt
    lr: PositiveFloat
    backbone_lr: PositiveFloat
    weight_decay: Annotated[float, Field(ge=0)]
    grad_clip: PositiveFloat | None
    val_fraction: Fraction
    sampling: Literal["frame", "episode"]  # uniform over frames, or over episodes first
    log_every: PositiveInt
    val_every: PositiveInt
    val_batches: PositiveInt
    ckpt_every: PositiveInt
    compile: bool


class EncodeConfig(Section):
    batch_size: PositiveInt


# --------------------------------------------------------------------------- evaluation


class EvaluateConfig(Section):
    episodes: PositiveInt
    seed: int  # first rollout seed; must not overlap the demonstrations' seeds
    max_steps: PositiveInt  # horizon: at least the slowest demonstration
    post_success_steps: NonNegInt
    n_workers: PositiveInt
    n_action_steps: PositiveInt  # steps executed per query (1 with temporal ensembling)
    temporal_ensemble_coeff: Annotated[float, Field(ge=0)] | None  # m of exp(-m i), or null
    n_samples: PositiveInt  # TO-Transformer's (h, z) samples per query
    video_camera: str

    @model_validator(mode="after")
    def _ensemble(self) -> EvaluateConfig:
        if self.temporal_ensemble_coeff is not None and self.n_action_steps != 1:
            raise ValueError(
                f"evaluate.temporal_ensemble_coeff={self.temporal_ensemble_coeff} needs "
                f"evaluate.n_action_steps=1, got {self.n_action_steps}"
            )
        return self


class ReportConfig(Section):
    tsne_points: Annotated[int, Field(ge=4)]  # frames per t-SNE panel (Fig. 4)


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
        return self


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
            raise ConfigError(f"{path}: cannot parse: {_one_line(e)}") from e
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
        raise ConfigError(f"{source}: {_one_line(e)}") from e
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


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split())


def dump_params(raw: dict[str, Any], path: str | Path, header: str = "") -> None:
    """Write a params dict as YAML (after a comment header), fully resolved, atomically."""
    from hactvq.io import atomic_path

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
