"""Time optimisation's choice among the TO-Transformer's sampled (h, z) pairs (paper Sec. IV-B).

The paper keeps the sample of least expected time cost among N draws. The TO learns time
only from demonstrations that all succeeded, so it has no notion of the risk of a pair the
data rarely shows: a pair drawn from the tail of p(h|s) p(z|s,h) may promise little time and
then fail (reports/stability/README.md). Each rule below is a way to weigh the promised time
against the pair's probability, `evaluate.selection` picks one:

* ``floor``: least time among the pairs with p >= ``min_pair_prob`` (none: the most probable);
  ``min_pair_prob: 0`` is the paper's rule. A fixed floor cannot fit every dataset: the rarer
  the fast operators, the more of the fast mode's pairs fall under it.
* ``relative``: least time among the pairs with p >= ``relative_floor`` x the most probable
  sampled pair's p. The floor moves with the state's own distribution: where p(h, z|s) is
  flat (many modes) it is low, where one pair dominates it is high.
* ``risk``: least ``E[T] + risk_weight * ln(p_max / p)``, with p_max the most probable sampled
  pair's: a pair pays ``risk_weight`` control steps per nat of improbability against the
  state's favourite, so a rare pair wins only when it promises enough time for its risk.
  ``risk_weight: 0`` is the paper's rule.

Pure tensor functions: (B, N) expected times and probabilities in, (B,) sample indices out.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

import torch
from torch import Tensor

SelectionKind = Literal["floor", "relative", "risk"]


class _SelectionSettings(Protocol):
    selection: SelectionKind
    min_pair_prob: float
    relative_floor: float
    risk_weight: float


@dataclass(frozen=True)
class SelectionRule:
    """Which sampled (h, z) time optimisation keeps; the fields of the other kinds are unused."""

    kind: SelectionKind
    min_pair_prob: float  # floor: the least probability a competing pair has
    relative_floor: float  # relative: the least fraction of the most probable pair's
    risk_weight: float  # risk: control steps per nat of improbability

    @classmethod
    def from_config(cls, ev: _SelectionSettings) -> SelectionRule:
        """The rule of `evaluate.*` (config.EvaluateConfig)."""
        return cls(ev.selection, ev.min_pair_prob, ev.relative_floor, ev.risk_weight)


PAPER_RULE = SelectionRule("floor", 0.0, 0.0, 0.0)
"""Sec. IV-B: the sample of minimum expected time cost, whatever its probability."""


def choose(t: Tensor, prob: Tensor, rule: SelectionRule) -> Tensor:
    """Per row of the (B, N) expected times `t` (steps) and pair probabilities `prob`: the
    index of the sample `rule` keeps -> (B,). Ties go to the first sample."""
    if rule.kind == "floor":
        return _least_time_among(t, prob >= rule.min_pair_prob, prob)
    p_max = prob.max(dim=1, keepdim=True).values  # (B, 1)
    if rule.kind == "relative":
        return _least_time_among(t, prob >= rule.relative_floor * p_max, prob)
    if rule.kind == "risk":
        # ln(p_max / p) >= 0; a zero-probability draw (a rounding tail) is never worth it
        nats = torch.log(p_max) - torch.log(prob.clamp_min(torch.finfo(prob.dtype).tiny))
        return (t + rule.risk_weight * nats).argmin(dim=1)  # (B,)
    raise ValueError(f"selection rule {rule.kind!r}: one of floor, relative, risk")


def _least_time_among(t: Tensor, allowed: Tensor, prob: Tensor) -> Tensor:
    """The least `t` of each row's allowed samples; a row with none keeps its most probable."""
    best = t.masked_fill(~allowed, torch.inf).argmin(dim=1)  # (B,)
    return torch.where(allowed.any(dim=1), best, prob.argmax(dim=1))


__all__ = ["PAPER_RULE", "SelectionKind", "SelectionRule", "choose"]
