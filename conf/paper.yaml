# The paper's experiment: all tasks, distributions and models, images, paper-sized networks,
# and the paper's rules (reporting/protocol.py: PAPER_RULES; tests/test_config.py checks each).
# Where the paper is silent (N, chunk size, training steps, ...) this file takes ACT's or the
# default's values (docs/DESIGN.md, "Inference and training switches"). For a GPU machine.
defaults:
  - default
  - _self_

experiment:
  tasks: [transfer_cube, insertion, cube_stack, cube_drop]
  dists: [const, uniform, normal, bimodal]
  models: [act, act_vq, hact, hact_vq]
  high_models: [hact, hact_vq]
  argmax_models: [hact_vq]
  paper_rule_models: []        # none: evaluate's rule below already is the paper's (floor 0), so
                               # hact_vq_paper would roll out exactly what hact_vq does

sim:
  obs_type: image
  cameras: [top]
  image_height: 240
  image_width: 320
  settle_steps: 20             # ACT's envs: 0, control starts while the cubes still fall

generate_demos:
  n_workers: 8

label_time:
  bin_size: 2
  n_bins: 300

policy:                        # the paper's sizes (ACT's)
  chunk_size: 100
  subgoal_offset: 100
  d_model: 512
  n_heads: 8
  dim_feedforward: 3200
  n_encoder_layers: 4
  n_decoder_layers: 7
  n_latent_encoder_layers: 4
  augment:
    kind: none                 # ACT's and the paper's: no image augmentation

high:
  d_model: 512
  n_heads: 8
  dim_feedforward: 3200
  n_encoder_layers: 4
  n_decoder_layers: 4
  image_encoder: own           # the paper trains the TO-Transformer on its own image input

models:                        # the paper's VQ-VAE (eq. 2-5): both loss terms weighted 1, no
  act_vq:                      # dead-code revival (this repository's addition)
    vq:
      commitment_weight: 1.0
      revive_dead_codes: false
      revive_until: null
  hact_vq:
    vq:
      commitment_weight: 1.0
      revive_dead_codes: false
      revive_until: null

train_gcact:
  steps: 30000
  batch_size: 8
  lr: 0.00001
  lr_schedule: constant
  backbone_lr: 0.00001

train_to:
  steps: 30000
  batch_size: 8
  lr: 0.00001
  backbone_lr: 0.00001

evaluate:
  selection: floor             # Sec. IV-B: the least expected time among the N samples,
  min_pair_prob: 0.0           # no floor
  max_steps: 1000
  success_hold: 10             # strict success; the paper's (4 reached once) is reported too
  vector_env: async            # images: the frames are the cost, one subprocess each
  n_action_steps: 1
  temporal_ensemble_coeff: 0.01
