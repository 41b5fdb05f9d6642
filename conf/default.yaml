# The main job's settings (`make repro`): composed into params.yaml by
#   hactvq config compose default -o params.yaml
# Every experiment setting lives here; nothing has a default in code.
experiment:
  name: hactvq                 # MLflow experiment
  train_seeds: [0, 1, 2]       # one trained model per seed and cell: results are seed means
  device: auto                 # auto: cuda when available, else cpu
  torch_threads: 2
  tasks: [transfer_cube]
  dists: [uniform, normal]
  models: [act, hact_vq]        # trained: act, act_vq, hact, hact_vq
  high_models: [hact_vq]        # the hierarchical ones among them (train_to)
  argmax_models: [hact_vq]      # also evaluated without TO: HACT-Vq (w/o TO)
  paper_rule_models: []         # also evaluated with the paper's selection rule: none here
  more_seeds:                   # more training seeds for a sub-matrix (a study's): none here
    train_seeds: []
    dists: []
    models: []
    high_models: []
    argmax_models: []
    paper_rule_models: []

tracking:
  enabled: true
  n_videos: 2
  n_failure_videos: 2          # failed rollouts replayed as videos (MLflow only)

# Where `hactvq study run` runs a study's datasets (README, "Studies on a cluster"): local, or
# a submitit job per dataset through a shared DVC remote and MLflow server.
executor:
  kind: local                  # `hactvq study run NAME --executor submitit` overrides it
  cluster: null                # slurm where sbatch is found, else submitit's local executor
  folder: .studies/_submitit   # job logs and pickles
  workdir: .studies/_jobs      # each job's clone; node-local: $TMPDIR/hactvq
  repo: null                   # this repository's folder (a shared filesystem)
  dvc_remote: null             # e.g. /shared/hactvq-dvc or s3://bucket/hactvq
  tracking_uri: null           # e.g. http://mlflow-host:5000
  cpus: 2
  gpus: 0
  mem_gb: 8.0
  timeout_min: 240
  partition: null
  slurm_extra: {}
  parallel: 8
  max_retries: 2
  max_requeues: 3

sim:
  obs_type: state              # state: qpos + env_state; image: cameras + qpos
  cameras: [top]
  image_height: 120
  image_width: 160
  render:                      # demos and rollouts must render identically
    shadows: false
    multisamples: 0
    fovy: {}                   # the scene's fields of view (gym-aloha's: top 78 degrees)
    mesh_detail: 1.0           # the scene's meshes; below 1 the cameras draw decimated copies
  hold_steps: 20
  settle_steps: 20             # 0.4 s: ACT's objects fall 3-4 cm, < 1e-4 m/s after 14 steps

# Speed factor v of the scripted expert (v = 2: twice as fast as ACT's plan).
speed_dists:
  const: {kind: const, speed: 1.0}
  uniform: {kind: uniform, low: 0.8, high: 2.0}
  normal: {kind: normal, mean: 1.4, std: 0.3, low: 0.8, high: 2.0}
  bimodal:                     # a team of expert and novice operators
    kind: bimodal
    low: 0.8
    high: 2.0
    fast: {mean: 1.8, std: 0.1}
    slow: {mean: 1.0, std: 0.1}
    weights: [0.3, 0.7]        # (fast, slow): few experts, many novices

generate_demos:
  n_episodes:                  # by task, as the paper (Sec. V-B)
    transfer_cube: 100
    insertion: 100
    cube_stack: 300
    cube_drop: 300
  seed: 0
  max_attempts_factor: 1.5
  n_workers: 2

label_time:
  bin_size: 10
  n_bins: 60

# ---------------------------------------------------------------- models
policy:                        # shared by every low-level model
  chunk_size: 20               # k
  subgoal_offset: 20           # j - i
  d_model: 128
  n_heads: 4
  dim_feedforward: 512
  n_encoder_layers: 2
  n_decoder_layers: 2
  n_latent_encoder_layers: 1   # phi_h, phi_z, ACT's CVAE encoder
  dropout: 0.1                 # ACT's; 0.0 trains faster to a lower val loss but rolls out worse
  backbone:                    # the ResNet-18 of image mode, at both levels
    widths: [64, 128, 256, 512]
    norm: group
    dilation: false            # ACT's and the paper's stride 32
  augment:                     # image mode, training only (conf/image.yaml: the CPU preset's)
    kind: shift                # DrQ's random shift
    shift_pad: 4
    crop_fraction: 0.9         # diffusion_policy's 76/84, when kind is crop

models:
  act:
    latent_dim: 32
    kl_weight: 10.0
  act_vq:
    n_style_codes: 16
    style_code_dim: 32
    style_weight: 1.0
    vq:
      commitment_weight: 0.25
      revive_dead_codes: true
      dead_code_window: 200
      revive_until: 900          # half the steps: later revivals go unlearned (reports/stability)
  hact:
    subgoal_code_dim: 32
    style_code_dim: 32
    kl_weight: 0.001
  hact_vq:
    n_subgoal_codes: 32        # n
    n_style_codes: 16          # m
    subgoal_code_dim: 32
    style_code_dim: 32
    subgoal_weight: 1.0        # c1
    style_weight: 1.0          # c2
    vq:
      commitment_weight: 0.25
      revive_dead_codes: true
      dead_code_window: 200
      revive_until: 900          # half the steps: later revivals go unlearned (reports/stability)

high:                          # TO-Transformer (hact_vq) or the regressor (hact)
  d_model: 128
  n_heads: 4
  dim_feedforward: 512
  n_encoder_layers: 2
  n_decoder_layers: 2
  dropout: 0.1
  image_encoder: shared        # image mode: reads GC-ACT's frozen image features (docs/DESIGN.md)
  style_ce_weight: 1.0         # c3
  time_weight: 1.0             # c4

# ---------------------------------------------------------------- training
train_gcact:                   # the fastest to ACT's and HACT-Vq's old val loss on 2 cores (README)
  steps: 1800
  task_steps: {}               # by task where a study's budget differs from steps: none here
  batch_size: 32
  lr: 0.001
  lr_schedule: cosine          # constant: ACT's; cosine: decayed to 0 over the steps
  backbone_lr: 0.0001
  backbone_weights: null       # a local ResNet-18 weights file; none can be downloaded
  weight_decay: 0.0001
  grad_clip: 10.0
  val_fraction: 0.1
  sampling: episode            # frame sampling weighs slow demos up to 2.5x (reports/stability)
  log_every: 50
  val_every: 300
  val_batches: 4
  ckpt_every: 600
  keep: last                   # last: the last step's weights; best_val: the least val loss
  compile: false
  precision: fp32              # bf16/auto: at most 1.1x on 2 cores, not taken (reports/throughput)

encode_codes:
  batch_size: 256

train_to:
  steps: 1000                  # the val loss of the TO-Transformer bottoms out near here
  batch_size: 64
  lr: 0.0003
  lr_schedule: constant        # constant: ACT's; cosine: decayed to 0 over the steps
  backbone_lr: 0.0001
  backbone_weights: null       # a local ResNet-18 weights file; none can be downloaded
  weight_decay: 0.0001
  grad_clip: 10.0
  val_fraction: 0.1
  sampling: episode            # frame sampling weighs slow demos up to 2.5x (reports/stability)
  log_every: 50
  val_every: 250
  val_batches: 4
  ckpt_every: 500
  keep: last                   # last: the last step's weights; best_val: the least val loss
  compile: false
  precision: fp32              # bf16/auto: at most 1.1x on 2 cores, not taken (reports/throughput)

# ---------------------------------------------------------------- evaluation
evaluate:
  episodes: 50
  seed: 1000000                # report seeds: no setting was chosen on them
  tuning_seed: 100000          # tuning seeds, `hactvq eval`'s: where min_pair_prob, revive_until
                               # and sampling were chosen (reports/stability)
  max_steps: 600               # the slowest demo (v = 0.8) takes 520 steps
  post_success_steps: 10       # then on, if need be, until a strict hold or max_steps
  success_hold: 10             # strict success: 4 held 0.2 s in a row; 1: the paper's only
  batch_size: 50               # every episode together: one policy forward a control step
  vector_env: sync             # state: 50 envs step in 38 ms in this process, 55 ms in
                               # subprocesses (their messages cost more than the physics)
  torch_threads: 1             # 2 measured up to 20x slower beside other work (OpenMP
                               # threads wait for a busy core at every small op)
  n_action_steps: 1            # query every step...
  temporal_ensemble_coeff: 0.01  # ...and average the overlapping chunks (ACT's m)
  n_samples: 10                # TO's (h, z) samples per query
  selection: risk              # which sampled pair wins (models/selection.py), chosen on the
                               # tuning seeds by the selection study (studies/selection)
  risk_weight: 10.0            # risk: steps charged per nat below the most probable sample
  min_pair_prob: 0.2           # floor (unused by risk); floor at 0 is the paper's rule
  relative_floor: 0.5          # relative (unused by risk): pairs at least this x the best's
  code_period: 1               # 1: the high level chooses at every query (the paper)
  ensemble_same_code: false    # false: ensemble every chunk (the paper)
  video_camera: top

report:
  tsne_points: 2000
  bootstrap_resamples: 10000
  bootstrap_seed: 0
  bootstrap_method: BCa
