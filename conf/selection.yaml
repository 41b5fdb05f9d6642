# The `selection` study of issue 29: which rule of the TO-Transformer's choice of (h, z)
# (evaluate.selection) finds the fast operators' behaviour without losing success, as the
# fast operators' share of the demonstrations changes. transfer_cube with object poses, ACT and
# HACT-Vq, three training seeds, the default profile's networks and steps. The pipeline trains
# the models; `hactvq selection run` rolls every rule out on the tuning seeds (never the report
# seeds) from the same trained models, and `hactvq selection table` reads the results.
defaults:
  - default
  - _self_

experiment:
  train_seeds: [0, 1, 2]
  tasks: [transfer_cube]
  # the fast operators' share: 10%, 30% (the default `bimodal`), 50%; then one-population speeds
  dists: [bimodal10, bimodal, bimodal50, uniform, normal]
  models: [act, hact_vq]
  high_models: [hact_vq]
  argmax_models: [hact_vq]

speed_dists:
  bimodal10:                   # one fast operator in ten
    kind: bimodal
    low: 0.8
    high: 2.0
    fast: {mean: 1.8, std: 0.1}
    slow: {mean: 1.0, std: 0.1}
    weights: [0.1, 0.9]
  bimodal50:                   # as many fast operators as slow
    kind: bimodal
    low: 0.8
    high: 2.0
    fast: {mean: 1.8, std: 0.1}
    slow: {mean: 1.0, std: 0.1}
    weights: [0.5, 0.5]
