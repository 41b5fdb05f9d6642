"""hactvq: Hierarchical Action Chunking Transformer with Vector Quantization (HACT-Vq).

The Python API (docs/API.md)::

    policy = hactvq.load_policy("models/transfer_cube-uniform-hact_vq-s0")  # Policy.from_pretrained
    result = hactvq.rollout(policy, "transfer_cube", seed=100000, video="episode.mp4")
"""

import importlib
import os
from typing import Any

# Headless rendering through EGL (Mesa) unless the user chose a GL backend. It must be set
# before mujoco/dm_control are first imported, so it lives at the package root.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

# Loaded on first use: `import hactvq` (every stage's first import) stays free of torch.
_LAZY = {
    "load_policy": "hactvq.models.policy",
    "Policy": "hactvq.models.policy",
    "rollout": "hactvq.experiment.evaluate",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'hactvq' has no attribute {name!r}")
