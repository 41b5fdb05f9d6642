# The whole DAG in minutes: what the end-to-end test runs.
defaults:
  - default
  - _self_

experiment:
  torch_threads: 1             # tiny networks; and `make test` runs a stage per core
  train_seeds: [0]             # one: the suite stays short; tests cover the seed axis
  dists: [uniform]
  models: [act, hact_vq]

tracking:
  n_videos: 1

sim:
  settle_steps: 20             # as default.yaml: the DAG runs from the settled start

speed_dists:                   # default.yaml's shapes at 2-3x the expert's speed: the frames
  const: {kind: const, speed: 2.0}   # simulated, rendered and rolled out are the run's cost,
  uniform: {kind: uniform, low: 2.0, high: 3.0}   # and the slowest demo is 245 steps, not 583
  normal: {kind: normal, mean: 2.5, std: 0.3, low: 2.0, high: 3.0}
  bimodal:
    kind: bimodal
    low: 2.0
    high: 3.0
    fast: {mean: 2.8, std: 0.1}
    slow: {mean: 2.2, std: 0.1}
    weights: [0.3, 0.7]

generate_demos:
  n_episodes: {transfer_cube: 4, insertion: 4, cube_stack: 4, cube_drop: 4}
  n_workers: 1

policy:
  d_model: 32
  dim_feedforward: 64
  n_encoder_layers: 1
  n_decoder_layers: 1

high:
  d_model: 32
  dim_feedforward: 64
  n_encoder_layers: 1
  n_decoder_layers: 1

train_gcact:
  steps: 20
  log_every: 5
  val_every: 10
  ckpt_every: 10

train_to:
  steps: 20
  log_every: 5
  val_every: 10
  ckpt_every: 10

evaluate:
  max_steps: 250               # the slowest demonstration above (cube_stack) and a margin
  episodes: 2
  batch_size: 2
  vector_env: sync             # two episodes: subprocesses would only cost their start
  success_hold: 10             # as default.yaml: the eval JSON carries the strict success

report:
  tsne_points: 200
  bootstrap_resamples: 1000
