"""The one training loop shared by both levels, its model files, devices and DDP plumbing.

`loop.train(policy, train_data, val_data, ...)` trains any nn.Module with
`forward(batch) -> (loss, metrics)` and `spec()`; `passes.full_pass` / `passes.evaluate_loss`
run a model over a dataset in order; `checkpoint` reads and writes finished models and
resumable checkpoints. Import the module you need: this package imports nothing, so reading
a model file (evaluate) does not load the training loop.
"""
