# The `table` study: the paper's Table I (Sec. V-B) with state observations on a CPU, every
# task x speed distribution x model. `make study NAME=table` runs it in .studies/table/ and
# commits its results under studies/table/.
defaults:
  - default
  - _self_

experiment:
  train_seeds: [0]             # every cell: one trained model ...
  tasks: [transfer_cube, insertion, cube_stack, cube_drop]
  dists: [const, uniform, normal, bimodal]
  models: [act, act_vq, hact, hact_vq]
  high_models: [hact, hact_vq]
  argmax_models: [hact_vq]
  more_seeds:                  # ... and three where the claim is tested: ACT vs HACT-Vq on
    train_seeds: [1, 2]        # mixed speeds
    dists: [uniform, normal]
    models: [act, hact_vq]
    high_models: [hact_vq]
    argmax_models: [hact_vq]

tracking:
  n_videos: 1
  n_failure_videos: 1
