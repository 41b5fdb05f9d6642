"""encode_codes: the frozen encoders' codes of every frame of a dataset and, for a high level
that reads them (high.image_encoder: shared), the GC-ACT's image features of every frame."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, cast

import numpy as np
from torch import Tensor

from hactvq.config import Params
from hactvq.data.dataset import ChunkDataset
from hactvq.data.store import EpisodeStore
from hactvq.experiment.common import high_reads_image_features, load_trained
from hactvq.models.pretrained import model_sha256
from hactvq.paths import Paths
from hactvq.reporting.metrics import code_perplexity
from hactvq.training.passes import full_pass


def encode_codes(p: Params, paths: Paths) -> EpisodeStore:
    """encode_codes: the frozen encoders' codes of every frame, as a new episode store;
    `data/image_features (N, N_img, policy.d_model)` too where the high level reads them."""

    model = str(paths.model)
    store = EpisodeStore.open(paths.labeled, required=("qpos", "action", "env_state"))
    net, _ = load_trained(p, paths, "low", [store])  # with these params, on this store
    every = ChunkDataset(
        store.data,
        store.episode_ends,
        np.arange(store.n_episodes),
        p.policy.chunk_size,
        p.policy.subgoal_offset,
        p.sim.obs_type,
        p.sim.cameras,
    )
    net.eval()  # no dropout, no augmentation (the centre crop)
    encode = cast(Callable[..., dict[str, Tensor]], net.encode)
    if high_reads_image_features(p, model):
        encode = functools.partial(encode, image_features=True)
    codes = full_pass(encode, every, batch_size=p.encode_codes.batch_size)
    order = np.argsort(every.frame_index)  # rows come in frame_index order; store by frame
    data = {k: np.ascontiguousarray(v[order]) for k, v in codes.items()}
    return EpisodeStore(
        data,
        store.episode_ends.copy(),
        dict(store.meta),
        {
            **{k: v for k, v in store.attrs.items() if k != "schema_version"},
            "model": model,
            "low_model": paths.gcact_config.as_posix(),
            "low_model_sha256": model_sha256(paths.model_dir, "low"),
        },
    )


def code_usage(codes: EpisodeStore) -> dict[str, Any]:
    """Histogram and perplexity of each codebook's indices over the training frames."""

    out: dict[str, Any] = {}
    for name, key in (("subgoal", "h_index"), ("style", "z_index")):
        if key in codes.data:
            counts = np.bincount(codes.data[key])
            out[f"{name}_codes_used"] = int((counts > 0).sum())
            out[f"{name}_perplexity"] = code_perplexity(dict(enumerate(counts.tolist())))
            out[f"{name}_histogram"] = counts.tolist()
    return out
