"""The one training loop shared by both levels, its checkpoints, devices and DDP plumbing.

`train(policy, train_data, val_data, ...)` (loop.py) trains any nn.Module with
`forward(batch) -> (loss, metrics)` and `spec()`; `full_pass` / `evaluate_loss` (passes.py)
run a model over a dataset in order; checkpoint.py reads and writes finished models and
resumable checkpoints.
"""

from hactvq.training.checkpoint import (
    CheckpointError,
    load_checkpoint,
    load_model,
    save_checkpoint,
)
from hactvq.training.loop import TrainResult, build_optimizer, train
from hactvq.training.passes import evaluate_loss, full_pass

__all__ = [
    "CheckpointError",
    "TrainResult",
    "build_optimizer",
    "evaluate_loss",
    "full_pass",
    "load_checkpoint",
    "load_model",
    "save_checkpoint",
    "train",
]
