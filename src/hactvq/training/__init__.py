"""The one training loop shared by both levels, its checkpoints, devices and DDP plumbing.

`loop.train(policy, train_data, val_data, run)` trains any nn.Module with
`forward(batch) -> (loss, metrics)` and `spec()` as a `loop.TrainRun` says (its train section,
seed, files, fingerprint, device); `passes.full_pass` / `passes.evaluate_loss` run a model
over a dataset in order; `checkpoint` reads and writes resumable checkpoints and
the loop's model record (the stages write finished models as safetensors + JSON:
models/pretrained.py). Import the module you need: this package imports nothing, so checking
a model's fingerprint (evaluate) does not load the training loop.
"""
