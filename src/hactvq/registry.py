"""The model registry: one line per trained model (robomimic's algorithm registry, as a table).

Each entry names the model's networks (``module.Class`` in ``hactvq.models``, by name so that
this module, and ``hactvq.config`` which reads it, import no torch), whether it is also evaluated
with argmax codes or with the paper's own selection rule, and its labels. Its settings are the
params section ``models.<name>`` (``hactvq.config.ModelsConfig``, checked against this table on
import). Everything that lists models reads this table: the params' model lists, the
evaluation variants, the report's rows.

Adding a baseline is its model file in ``hactvq/models/``, its section in ``config.py`` and
one line here.
"""

from __future__ import annotations

from typing import NamedTuple


class ModelEntry(NamedTuple):
    low: str  # the low-level network, "module.Class" of hactvq.models (train_gcact)
    high: str | None  # its high-level network (train_to), None for the flat baselines
    argmax: bool  # also evaluated with argmax codes: the paper's "w/o TO" ablation
    # also evaluated with the paper's selection rule (least expected time among all N samples,
    # Sec. IV-B) in place of `evaluate.selection`'s: a TO-Transformer high level only
    paper_rule: bool
    label: str  # the name in the report's tables
    style_label: str  # what Fig. 4's t-SNE of its style codes shows


MODELS: dict[str, ModelEntry] = {
    "act": ModelEntry("act.ACT", None, False, False, "ACT", "ACT (VAE latent)"),
    "act_vq": ModelEntry("act.ACT", None, False, False, "ACT-Vq", "ACT-Vq (VQ style)"),
    "hact": ModelEntry(
        "gc_act.GCACT",
        "to_transformer.HighLevelRegressor",
        False,
        False,
        "HACT",
        "HACT (continuous style)",
    ),
    "hact_vq": ModelEntry(
        "gc_act.GCACT",
        "to_transformer.TOTransformer",
        True,
        True,
        "HACT-Vq",
        "HACT-Vq (VQ style, pre-quantization)",
    ),
}

HIERARCHICAL_MODELS = tuple(name for name, e in MODELS.items() if e.high is not None)
ARGMAX_MODELS = tuple(name for name, e in MODELS.items() if e.argmax)
ARGMAX_SUFFIX = "_argmax"
TO_HIGH = "to_transformer.TOTransformer"  # the one high level that samples (h, z) pairs
PAPER_RULE_MODELS = tuple(name for name, e in MODELS.items() if e.paper_rule)
PAPER_RULE_SUFFIX = "_paper"

_no_to = [name for name in PAPER_RULE_MODELS if MODELS[name].high != TO_HIGH]
if _no_to:  # the rule picks among the TO's sampled pairs: nothing to pick among without one
    raise ValueError(f"registry: paper_rule models {_no_to} have no {TO_HIGH} high level")


class Variant(NamedTuple):
    """What `evaluate` runs: a trained model and how its high level picks codes."""

    model: str
    argmax: bool  # argmax codes instead of the TO-Transformer's least expected time
    label: str
    # the paper's selection rule (floor 0: least expected time among all N samples) in place
    # of `evaluate.selection`'s; every other `evaluate` setting as the params say
    paper_rule: bool = False


def _variants() -> dict[str, Variant]:
    out: dict[str, Variant] = {}
    for name, e in MODELS.items():
        if e.argmax:  # the ablation first: the report's rows read "w/o TO", then the full model
            out[name + ARGMAX_SUFFIX] = Variant(name, True, f"{e.label} (w/o TO)")
        out[name] = Variant(name, False, e.label)
        if e.paper_rule:  # after the model: its row beside the default rule's
            out[name + PAPER_RULE_SUFFIX] = Variant(name, False, f"{e.label} (paper's rule)", True)
    return out


VARIANTS: dict[str, Variant] = _variants()
