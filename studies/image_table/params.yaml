# Composed from conf/image_table.yaml by `hactvq study run image_table` (commit d8852d6284ba).
# the sweep (DVC matrix: tasks x dists x models x train_seeds) and device
experiment:
  # MLflow experiment that every stage logs to
  name: hactvq
  # training seeds (a DVC matrix axis): one model per seed and cell, each seed setting its initial
  # weights, batches and train/val split
  train_seeds: [0]
  # auto: cuda when available, else cpu
  device: auto
  # torch's intra-op CPU threads in training
  torch_threads: 2
  # simulated tasks of the sweep
  tasks: [transfer_cube, insertion, cube_stack, cube_drop]
  # speed distributions of the sweep: keys of speed_dists
  dists: [const, uniform, normal, bimodal]
  # models trained and evaluated: act, act_vq, hact, hact_vq
  models: [act, act_vq, hact, hact_vq]
  # the hierarchical ones of models, in order: their high level is train_to's
  high_models: [hact, hact_vq]
  # also evaluated with argmax codes instead of TO: HACT-Vq (w/o TO)
  argmax_models: [hact_vq]
  # also evaluated with the paper's selection rule (floor 0: least expected time among all samples)
  # in place of evaluate.selection's: HACT-Vq (paper's rule)
  paper_rule_models: [hact_vq]
  # more training seeds for a sub-matrix (tasks x its dists x its models)
  more_seeds:
    # extra training seeds, none of them in experiment.train_seeds
    train_seeds: [1, 2]
    # the speed distributions that get them: of experiment.dists
    dists: [uniform, normal]
    # the models that get them: of experiment.models
    models: [act, hact_vq]
    # the hierarchical ones of models, in order
    high_models: [hact_vq]
    # the ones of models also evaluated with argmax codes
    argmax_models: [hact_vq]
    # the ones of models also evaluated with the paper's selection rule
    paper_rule_models: [hact_vq]

# MLflow logging (a change reruns no stage)
tracking:
  # log runs, params, metrics and videos to MLflow
  enabled: true
  # rollouts per evaluation saved as mp4
  n_videos: 1
  # failed rollouts per evaluation replayed (same seeds) and saved as mp4
  n_failure_videos: 1

# where `hactvq study run` runs each dataset, and each job's resources (a change reruns no stage)
executor:
  # local: dataset after dataset in .studies/NAME; submitit: a job per dataset (`hactvq study run
  # --executor` overrides it)
  kind: local
  # submitit's cluster: slurm, local (a process per job on this machine), debug (in this process);
  # null: slurm where sbatch is found, else local
  cluster: null
  # submitit's folder of job logs and pickles, one subfolder per job id, on a filesystem the jobs
  # share with this machine (relative: to the repository)
  folder: .studies/_submitit
  # where a job clones the study, a folder per dataset; $VARS are expanded on the job's machine
  # ($TMPDIR/hactvq: node-local; a shared path lets a retry reuse it)
  workdir: .studies/_jobs
  # the git URL or path the jobs clone the study's commit from (push it first); null: this
  # repository's folder, on a filesystem the jobs share
  repo: null
  # the DVC remote every job pulls from and pushes to: a shared folder, s3://bucket/path, ...
  # (relative: to the repository); required by submitit
  dvc_remote: null
  # MLflow tracking URI of the study's stages, every job's included: an `mlflow server`
  # (http://host:5000), which submitit needs; null: MLFLOW_TRACKING_URI, else the repository's
  # mlflow.db
  tracking_uri: null
  # CPUs per job (Slurm's --cpus-per-task)
  cpus: 2
  # GPUs per job (--gpus-per-node)
  gpus: 0
  # memory per job, GB
  mem_gb: 8.0
  # time limit per job in minutes; at the limit, or preempted, the job pushes what finished and is
  # requeued
  timeout_min: 240
  # Slurm partition; null: the cluster's default
  partition: null
  # more sbatch options, without dashes ({account: x, qos: y, constraint: z})
  slurm_extra: {}
  # jobs running at once on Slurm (the array's parallelism); submitit's local executor runs every
  # job at once
  parallel: 8
  # resubmissions of a job that failed, each resuming from the DVC remote
  max_retries: 2
  # requeues of a job at its time limit or preempted (submitit's max_num_timeout)
  max_requeues: 3

# the simulator: observations, cameras, rendering
sim:
  # state: qpos + env_state; image: cameras + qpos
  obs_type: image
  # the policy's cameras in image mode; checked against the scenes in either mode
  cameras: [top]
  # camera image height in pixels
  image_height: 60
  # camera image width in pixels
  image_width: 80
  # renderer settings
  render:
    # cast shadows (about 10x slower on a CPU rasteriser)
    shadows: false
    # MSAA samples of the offscreen buffer (0: off); drivers allow at most 8 to 32
    multisamples: 0
    # vertical field of view in degrees per camera, replacing the scene's (gym-aloha's top camera:
    # 78); {}: the scene's. A narrower one zooms onto the table
    fovy:
      top: 50
    # fraction of their triangles the drawn meshes keep (1: the scene's meshes); below 1 the cameras
    # draw decimated copies (a frame costs about its triangles), the physics unchanged
    mesh_detail: 0.25
  # steps the expert holds still after its plan ends
  hold_steps: 20
  # control steps (20 ms each) the drawn objects fall and come to rest, arms held at the start pose,
  # before the first observation of a demo or rollout; 0: none
  settle_steps: 20

# named distributions of the expert's speed factor v, each by its kind
speed_dists:
  const:
    # const: every episode at the same speed factor v
    kind: const
    # v: the speed factor (2: twice as fast as ACT's plan)
    speed: 1.0
  uniform:
    # uniform: v drawn uniformly from [low, high]
    kind: uniform
    # slowest speed factor v
    low: 0.8
    # fastest speed factor v: it sets the shortest episode
    high: 2.0
  normal:
    # normal: v from a normal(mean, std) truncated to [low, high]
    kind: normal
    # mean of v before truncation
    mean: 1.4
    # standard deviation of v before truncation
    std: 0.3
    # slowest speed factor v
    low: 0.8
    # fastest speed factor v: it sets the shortest episode
    high: 2.0
  bimodal:
    # bimodal: a fast and a slow population of operators, truncated normals
    kind: bimodal
    # slowest speed factor v
    low: 0.8
    # fastest speed factor v: it sets the shortest episode
    high: 2.0
    # the fast (expert) operators; mean above slow.mean
    fast:
      # mean speed factor v of this population
      mean: 1.8
      # standard deviation of v in this population
      std: 0.1
    # the slow (novice) operators
    slow:
      # mean speed factor v of this population
      mean: 1.0
      # standard deviation of v in this population
      std: 0.1
    # (fast, slow): mixture weights of the populations, summing to 1
    weights: [0.3, 0.7]

# the scripted experts' demonstrations, one dataset per (task, dist)
generate_demos:
  # successful demonstrations per dataset, by task (the paper: 100 for transfer_cube and insertion,
  # 300 for cube_stack and cube_drop)
  n_episodes:
    transfer_cube: 100
    insertion: 100
    cube_stack: 300
    cube_drop: 300
  # episode e is seeded seed + e, so datasets of different sizes share a prefix
  seed: 0
  # give up after factor * n_episodes attempts (above 100 the expert is broken)
  max_attempts_factor: 1.5
  # simulation processes
  n_workers: 2

# time labels (Sec. IV-C): T_i, the steps left in the episode, binned
label_time:
  # control steps per time-cost bin of T_i
  bin_size: 10
  # time-cost bins, one TO logit each; T_i past n_bins * bin_size is in the last; at least 2 (one
  # bin tells no fast plan from a slow one)
  n_bins: 60

# what every low-level model shares (ACT, ACT-Vq, HACT, HACT-Vq's GC-ACT)
policy:
  # k: actions per chunk a_{i:i+k} (paper Sec. III-A); fits the shortest episode
  chunk_size: 20
  # j - i: steps from s_i to its subgoal s_j; shorter than the shortest episode
  subgoal_offset: 20
  # transformer width
  d_model: 128
  # attention heads; they must divide d_model
  n_heads: 4
  # feed-forward width of every transformer layer
  dim_feedforward: 512
  # layers of the observation encoder
  n_encoder_layers: 2
  # layers of the action decoder (k queries)
  n_decoder_layers: 2
  # layers of phi_h and phi_z (GC-ACT) or of ACT's CVAE encoder
  n_latent_encoder_layers: 1
  # dropout of every transformer layer
  dropout: 0.1
  # the ResNet-18 of the camera images (image mode), at both levels
  backbone:
    # ResNet-18 stage widths (image mode only); torchvision's: 64, 128, 256, 512
    widths: [16, 32, 64, 128]
    # ResNet normalization: batch (ACT's; its statistics frozen when backbone_weights loads a file,
    # as ACT does) or group (batch-independent: diffusion_policy's for CNNs trained from scratch)
    norm: group
    # DETR's DC5: layer4 dilated instead of strided, so stride 16 instead of 32 and 4x the image
    # tokens (a small object spans more of the feature map); same weights
    dilation: false
  # augmentation of the camera images in training (image mode), at both levels
  augment:
    # none; shift: DrQ's random shift (edge-padded by shift_pad, cropped back to the image size;
    # eval sees the image as it is); crop: diffusion_policy's random crop of crop_fraction of each
    # side (eval: the centre crop)
    kind: shift
    # shift: padding in pixels, so shifts of up to +-shift_pad (DrQ: 4 at 84x84)
    shift_pad: 4
    # crop: the crop's sides as a fraction of the image's (diffusion_policy: 76/84, 0.9)
    crop_fraction: 0.9

# what sets each low-level model apart
models:
  # ACT (Zhao et al. 2023): a Gaussian CVAE style
  act:
    # dimension of the Gaussian style latent z
    latent_dim: 32
    # weight of the KL term beside the L1 action loss
    kl_weight: 10.0
  # ACT-Vq: ACT with a vector-quantized style
  act_vq:
    # m: style codebook entries
    n_style_codes: 16
    # dimension of each style code
    style_code_dim: 32
    # weight of the style VQ loss (eq. 3) beside the L1 action loss
    style_weight: 1.0
    # the style quantizer's settings
    vq:
      # beta: weight of the commitment term ||x - sg[x_q]||^2 (the paper's eq. 3: 1)
      commitment_weight: 0.25
      # re-initialize a dead code from a recent encoder output
      revive_dead_codes: true
      # training steps without use after which a code is dead
      dead_code_window: 200
      # no revival after this many training steps, so that the decoder learns the last revived
      # codes; null: revive throughout
      revive_until: 900
  # HACT: GC-ACT with a continuous subgoal and style (no VQ)
  hact:
    # dimension of the subgoal embedding h
    subgoal_code_dim: 32
    # dimension of the Gaussian style latent z
    style_code_dim: 32
    # weight of the style's KL(q(z) || N(0, I)) beside the L1 action loss
    kl_weight: 0.001
  # HACT-Vq's GC-ACT: subgoal and style codebooks (eqs. 2-7)
  hact_vq:
    # n: subgoal codebook entries (codes h^q)
    n_subgoal_codes: 32
    # m: style codebook entries (codes z^q)
    n_style_codes: 16
    # dimension of each subgoal code
    subgoal_code_dim: 32
    # dimension of each style code
    style_code_dim: 32
    # c1: weight of the subgoal VQ loss (eq. 7)
    subgoal_weight: 1.0
    # c2: weight of the style VQ loss (eq. 7)
    style_weight: 1.0
    # settings of both quantizers, subgoal and style
    vq:
      # beta: weight of the commitment term ||x - sg[x_q]||^2 (the paper's eq. 3: 1)
      commitment_weight: 0.25
      # re-initialize a dead code from a recent encoder output
      revive_dead_codes: true
      # training steps without use after which a code is dead
      dead_code_window: 200
      # no revival after this many training steps, so that the decoder learns the last revived
      # codes; null: revive throughout
      revive_until: 1800

# the high level: TO-Transformer (hact_vq) or the regressor (hact)
high:
  # transformer width
  d_model: 128
  # attention heads; they must divide d_model
  n_heads: 4
  # feed-forward width of every transformer layer
  dim_feedforward: 512
  # layers of the observation encoder
  n_encoder_layers: 2
  # layers of the causal decoder over (h, z, time) (TO-Transformer only)
  n_decoder_layers: 2
  # dropout of every transformer layer
  dropout: 0.1
  # image mode: shared: the high level reads its GC-ACT's frozen image features (computed once per
  # frame by encode_codes, and once per control step at inference), so train_to runs no CNN; own: a
  # ResNet-18 of its own (policy.backbone), trained on the images (the paper)
  image_encoder: shared
  # c3: weight of the style-code cross-entropy in the TO loss (Sec. IV-B)
  style_ce_weight: 1.0
  # c4: weight of the time-bin cross-entropy in the TO loss (Sec. IV-B)
  time_weight: 1.0

# training of the low level (GC-ACT, or an ACT baseline)
train_gcact:
  # optimizer steps
  steps: 3600
  # optimizer steps for the tasks named here, `steps` for the others ({}: `steps` everywhere); a
  # study's per-task budget, the same for every model of a task
  task_steps: {}
  # samples per step, global: each rank draws its share
  batch_size: 32
  # AdamW learning rate (at most 1)
  lr: 0.001
  # constant: lr at every step (ACT, the paper); cosine: lr decayed to 0 over the steps by a half
  # cosine
  lr_schedule: cosine
  # AdamW learning rate of the ResNet backbone (image mode)
  backbone_lr: 0.001
  # a local torchvision-layout ResNet-18 file that initializes the backbone (image mode), or null:
  # random init (none can be downloaded)
  backbone_weights: null
  # AdamW weight decay
  weight_decay: 0.0001
  # largest gradient norm, or null: no clipping
  grad_clip: 10.0
  # fraction of the episodes held out for validation (seeded by the train seed)
  val_fraction: 0.1
  # frame: uniform over frames; episode: an episode uniformly, then a frame
  sampling: episode
  # steps between logs of the training metrics
  log_every: 50
  # steps between validation passes
  val_every: 300
  # batches of fixed validation samples per validation pass
  val_batches: 4
  # steps between resumable checkpoints
  ckpt_every: 600
  # the finished model's weights: the last step's, or those of the validation pass with the least
  # loss
  keep: last
  # wrap the model in torch.compile
  compile: false
  # training steps' matmuls and convolutions: fp32; bf16 (autocast; losses, VQ distances, norms and
  # weights stay fp32); auto: bf16 for a CNN on a CPU with native bf16
  precision: fp32

# the frozen low-level encoders' codes of every training frame
encode_codes:
  # frames per forward pass
  batch_size: 256

# training of the high level (TO-Transformer or regressor)
train_to:
  # optimizer steps
  steps: 1000
  # samples per step, global: each rank draws its share
  batch_size: 64
  # AdamW learning rate (at most 1)
  lr: 0.0003
  # constant: lr at every step (ACT, the paper); cosine: lr decayed to 0 over the steps by a half
  # cosine
  lr_schedule: constant
  # AdamW learning rate of the ResNet backbone (image mode)
  backbone_lr: 0.0001
  # a local torchvision-layout ResNet-18 file that initializes the backbone (image mode), or null:
  # random init (none can be downloaded)
  backbone_weights: null
  # AdamW weight decay
  weight_decay: 0.0001
  # largest gradient norm, or null: no clipping
  grad_clip: 10.0
  # fraction of the episodes held out for validation (seeded by the train seed)
  val_fraction: 0.1
  # frame: uniform over frames; episode: an episode uniformly, then a frame
  sampling: episode
  # steps between logs of the training metrics
  log_every: 50
  # steps between validation passes
  val_every: 250
  # batches of fixed validation samples per validation pass
  val_batches: 4
  # steps between resumable checkpoints
  ckpt_every: 500
  # the finished model's weights: the last step's, or those of the validation pass with the least
  # loss
  keep: last
  # wrap the model in torch.compile
  compile: false
  # training steps' matmuls and convolutions: fp32; bf16 (autocast; losses, VQ distances, norms and
  # weights stay fp32); auto: bf16 for a CNN on a CPU with native bf16
  precision: fp32

# seeded closed-loop rollouts of every variant
evaluate:
  # rollouts per (task, dist, variant)
  episodes: 50
  # report seeds: the pipeline rolls out seeds [seed, seed + episodes), on which no setting may be
  # chosen; disjoint from the tuning and the demonstrations' seeds
  seed: 1000000
  # tuning seeds: [tuning_seed, tuning_seed + episodes), where settings are chosen (`hactvq eval`'s
  # default); disjoint from the report and the demonstrations' seeds
  tuning_seed: 100000
  # horizon in control steps: at least the slowest demonstration
  max_steps: 600
  # steps still run after the first success (more until a strict hold)
  post_success_steps: 10
  # strict success: reward 4 held this many consecutive control steps (a rollout runs on until it is
  # seen or max_steps); 1: the paper's success, 4 reached once
  success_hold: 10
  # episodes rolled out together, with one batched policy forward per control step for all that
  # still run; 1: one episode at a time
  batch_size: 50
  # where a batch's simulators run: async, each in a subprocess (gymnasium's AsyncVectorEnv); sync,
  # one after another in the evaluating process (SyncVectorEnv)
  vector_env: async
  # torch's intra-op CPU threads of the policy
  torch_threads: 1
  # actions executed per query (1 with temporal ensembling)
  n_action_steps: 1
  # ACT's m: chunks weighted exp(-m i), i = 0 the oldest; null: no ensembling
  temporal_ensemble_coeff: 0.01
  # N: the TO-Transformer's (h, z) samples per query
  n_samples: 10
  # which sampled (h, z) TO keeps (models/selection.py): floor, the least expected time among pairs
  # at least min_pair_prob probable; relative, among pairs at least relative_floor x the most
  # probable sample's probability; risk, the least expected time + risk_weight x ln(most probable /
  # its probability)
  selection: risk
  # risk: control steps a pair's expected time is charged per nat of improbability against the most
  # probable sample; 0: the paper
  risk_weight: 10.0
  # floor: TO keeps the least expected time among the sampled (h, z) whose probability p(h|s)
  # p(z|s,h) is at least this (else the most probable); 0: the paper
  min_pair_prob: 0.2
  # relative: only sampled pairs at least this fraction of the most probable sample's probability
  # compete on time; 0: the paper
  relative_floor: 0.5
  # control steps a chosen (h, z) is held before the high level chooses again; 1: at every query
  # (the paper)
  code_period: 1
  # temporal ensembling averages only chunks predicted under the current (h, z); false: every chunk
  # (the paper)
  ensemble_same_code: false
  # camera of the rollout videos
  video_camera: top

# the report: Table I, Fig. 3-5 and the paired comparisons
report:
  # frames per t-SNE panel (Fig. 4); the bound keeps t-SNE to minutes
  tsne_points: 2000
  # bootstrap resamples of the rollout seeds behind each paired comparison's 95% interval
  bootstrap_resamples: 10000
  # seed of the bootstrap's generator: the same report on every rerun
  bootstrap_seed: 0
  # scipy.stats.bootstrap's interval method (BCa: bias-corrected and accelerated)
  bootstrap_method: BCa
