# The `budget` study: is a task's low success the method or our CPU training budget? The
# table study trains every low level 1800 steps at batch 32 (about 1.8 passes over 100
# insertion demonstrations; the recipe was chosen on transfer_cube, reports/throughput/).
# Here insertion with constant speed, where the table's ACT, HACT and HACT-Vq all succeed in
# 16-26% of rollouts (the paper: 70-80%), trains three times as long, all else equal.
# Compared with studies/table/ in studies/README.md.
defaults:
  - default
  - _self_

experiment:
  tasks: [insertion]
  dists: [const]
  models: [act, hact_vq]
  high_models: [hact_vq]
  argmax_models: [hact_vq]
  train_seeds: [0]             # the table's seed: the same split and initial weights

train_gcact:
  steps: 5400                  # 3 x 1800; the cosine schedule stretches with it
  ckpt_every: 1800
