"""HACT-Vq models (torch only): GC-ACT, TO-Transformer, ACT baselines and the policies.

The paper's symbols and their names here (``SubgoalEncoder``, ``subgoal_vq``,
``n_subgoal_codes``, ...) are in one table, docs/glossary.md.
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
