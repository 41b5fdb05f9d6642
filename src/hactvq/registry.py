"""The model registry: one line per trained model (robomimic's algorithm registry, as a table).

Each entry names the model's networks (``module.Class`` in ``hactvq.models``, by name so that
this module, and ``hactvq.config`` which reads it, import no torch), whether it is also evaluated
with argmax codes, and its labels. Its settings are the params section ``models.<name>``
(``hactvq.config.ModelsConfig``, checked against this table on import). Everything that lists
models reads this table: the params' model lists, the evaluation variants, the report's rows.

Adding a baseline is its model file in ``hactvq/models/``, its section in ``config.py`` and
one line here.
"""

from __future__ import annotations

from typing import NamedTuple


class ModelEntry(NamedTuple):
    low: str  # the low-level network, "module.Class" of hactvq.models (train_gcact)
    high: str | None  # its high-level network (train_to), None for the flat baselines
    argmax: bool  # also evaluated with argmax codes: the paper's "w/o TO" ablation
    label: str  # the name in the report's tables
    style_label: str  # what Fig. 4's t-SNE of its style codes shows


MODELS: dict[str, ModelEntry] = {
    "act": ModelEntry("act.ACT", None, False, "ACT", "ACT (VAE latent)"),
    "act_vq": ModelEntry("act.ACT", None, False, "ACT-Vq", "ACT-Vq (VQ style)"),
    "hact": ModelEntry(
        "gc_act.GCACT",
        "to_transformer.HighLevelRegressor",
        False,
        "HACT",
        "HACT (continuous style)",
    ),
    "hact_vq": ModelEntry(
        "gc_act.GCACT",
        "to_transformer.TOTransformer",
        True,
        "HACT-Vq",
        "HACT-Vq (VQ style, pre-quantization)",
    ),
}

HIERARCHICAL_MODELS = tuple(name for name, e in MODELS.items() if e.high is not None)
ARGMAX_MODELS = tuple(name for name, e in MODELS.items() if e.argmax)
ARGMAX_SUFFIX = "_argmax"


class Variant(NamedTuple):
    """What `evaluate` runs: a trained model and how its high level picks codes."""

    model: str
    argmax: bool  # argmax codes instead of the TO-Transformer's least expected time
    label: str


def _variants() -> dict[str, Variant]:
    out: dict[str, Variant] = {}
    for name, e in MODELS.items():
        if e.argmax:  # the ablation first: the report's rows read "w/o TO", then the full model
            out[name + ARGMAX_SUFFIX] = Variant(name, True, f"{e.label} (w/o TO)")
        out[name] = Variant(name, False, e.label)
    return out


VARIANTS: dict[str, Variant] = _variants()
