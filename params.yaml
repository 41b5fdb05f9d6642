# Composed from conf/default.yaml by `hactvq config compose default`.
experiment:
  name: hactvq
  seed: 0
  device: auto
  torch_threads: 2
  tasks: [transfer_cube]
  dists: [uniform, normal]
  models: [act, hact_vq]
  high_models: [hact_vq]
  argmax_models: [hact_vq]
tracking:
  enabled: true
  n_videos: 2
sim:
  obs_type: state
  cameras: [top]
  image_height: 120
  image_width: 160
  render:
    shadows: false
    multisamples: 0
  hold_steps: 20
speed_dists:
  const:
    kind: const
    speed: 1.0
  uniform:
    kind: uniform
    low: 0.8
    high: 2.0
  normal:
    kind: normal
    mean: 1.4
    std: 0.3
    low: 0.8
    high: 2.0
  bimodal:
    kind: bimodal
    low: 0.8
    high: 2.0
    fast:
      mean: 1.8
      std: 0.1
    slow:
      mean: 1.0
      std: 0.1
    weights: [0.3, 0.7]
generate_demos:
  n_episodes: 100
  seed: 0
  max_attempts_factor: 1.5
  n_workers: 2
label_time:
  bin_size: 10
  n_bins: 60
policy:
  chunk_size: 20
  subgoal_offset: 20
  d_model: 128
  n_heads: 4
  dim_feedforward: 512
  n_encoder_layers: 2
  n_decoder_layers: 2
  n_latent_encoder_layers: 1
  dropout: 0.1
  backbone_widths: [64, 128, 256, 512]
  backbone_norm: group
  backbone_weights: null
models:
  act:
    latent_dim: 32
    kl_weight: 10.0
  act_vq:
    n_style_codes: 16
    style_code_dim: 32
    style_weight: 1.0
    commitment_weight: 0.25
    revive_dead_codes: true
    dead_code_window: 200
  hact:
    subgoal_code_dim: 32
    style_code_dim: 32
    kl_weight: 0.001
  hact_vq:
    n_subgoal_codes: 32
    n_style_codes: 16
    subgoal_code_dim: 32
    style_code_dim: 32
    subgoal_weight: 1.0
    style_weight: 1.0
    commitment_weight: 0.25
    revive_dead_codes: true
    dead_code_window: 200
high:
  d_model: 128
  n_heads: 4
  dim_feedforward: 512
  n_encoder_layers: 2
  n_decoder_layers: 2
  dropout: 0.1
  style_ce_weight: 1.0
  time_weight: 1.0
train_gcact:
  steps: 4000
  batch_size: 32
  lr: 0.0003
  backbone_lr: 0.0001
  weight_decay: 0.0001
  grad_clip: 10.0
  val_fraction: 0.1
  sampling: frame
  log_every: 50
  val_every: 250
  val_batches: 4
  ckpt_every: 500
  compile: false
encode_codes:
  batch_size: 256
train_to:
  steps: 1000
  batch_size: 64
  lr: 0.0003
  backbone_lr: 0.0001
  weight_decay: 0.0001
  grad_clip: 10.0
  val_fraction: 0.1
  sampling: frame
  log_every: 50
  val_every: 250
  val_batches: 4
  ckpt_every: 500
  compile: false
evaluate:
  episodes: 50
  seed: 100000
  max_steps: 600
  post_success_steps: 10
  n_workers: 2
  n_action_steps: 1
  temporal_ensemble_coeff: 0.01
  n_samples: 10
  video_camera: top
report:
  tsne_points: 2000
