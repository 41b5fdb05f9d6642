"""HACT-Vq models (torch only): GC-ACT, TO-Transformer, ACT baselines and the policies.

Paper symbol -> code: a_{t:t+k} -> ``action`` / ``chunk_size``; phi_h, phi_z ->
``SubgoalEncoder``, ``StyleEncoder``; h^q (n codes), z^q (m codes) -> ``subgoal_vq``
(``n_subgoal_codes``), ``style_vq`` (``n_style_codes``); c1, c2 -> ``subgoal_weight``,
``style_weight``; c3, c4 -> ``style_ce_weight``, ``time_weight``; TO samples -> ``n_samples``.
"""

from hactvq.models.act import ACT
from hactvq.models.gc_act import GCACT
from hactvq.models.networks import build_model, build_model_from_spec, network_class
from hactvq.models.normalizer import Normalizer
from hactvq.models.policy import (
    ACTPolicy,
    ChunkPolicy,
    HierarchicalPolicy,
    Policy,
    PretrainedConfig,
    TemporalEnsembler,
    build_policy,
    load_policy,
)
from hactvq.models.pretrained import PretrainedError, load_level, save_level
from hactvq.models.to_transformer import HighLevelRegressor, TOTransformer
from hactvq.models.vq import VectorQuantizer

__all__ = [
    "ACT",
    "GCACT",
    "ACTPolicy",
    "ChunkPolicy",
    "HierarchicalPolicy",
    "HighLevelRegressor",
    "Normalizer",
    "Policy",
    "PretrainedConfig",
    "PretrainedError",
    "TOTransformer",
    "TemporalEnsembler",
    "VectorQuantizer",
    "build_model",
    "build_model_from_spec",
    "build_policy",
    "load_level",
    "load_policy",
    "network_class",
    "save_level",
]
