"""hactvq: Hierarchical Action Chunking Transformer with Vector Quantization (HACT-Vq)."""

import os

# Headless rendering through EGL (Mesa) unless the user chose a GL backend. It must be set
# before mujoco/dm_control are first imported, so it lives at the package root.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
