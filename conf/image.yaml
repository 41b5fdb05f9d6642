# The CPU image preset, and the `image` study of issue 12 (`make study NAME=image`): the
# paper's observations (GC-ACT: one camera image and the joint positions; TO-Transformer: the
# image only) on 2 cores, transfer_cube with mixed speeds, ACT against HACT-Vq (with and
# without TO), 100 demonstrations and 50 rollouts per cell, as the default profile.
#
# The image settings below were chosen by `hactvq bench screen-image` on a quiet 2-core
# machine (rows in reports/throughput/image.jsonl, read in reports/throughput/README.md):
# `hactvq bench --preset image` shows this preset's figures beside the issue's targets
# (HACT-Vq <= 20 ms per control step, GC-ACT training >= 100 samples/s).
defaults:
  - default
  - _self_

experiment:
  train_seeds: [0]             # one seed: the study's 3-hour budget on 2 cores (issue 12)
  tasks: [transfer_cube]
  dists: [uniform, normal, const]  # const last: the study commits each dataset as it lands
  models: [act, hact_vq]
  high_models: [hact_vq]
  argmax_models: [hact_vq]     # HACT-Vq (w/o TO)

sim:
  obs_type: image
  cameras: [top]               # ACT's sim tasks train on the top camera alone
  image_height: 60             # 480x640 / 8, the camera's 3:4; a 2x3 feature map (6 tokens),
  image_width: 80              # as the 64x80 that trained image ACT 3x faster than 120x160
  render:
    fovy: {top: 50}            # zoomed onto the table: at gym-aloha's 78 degrees the cube is
                               # 2-4 pixels, the CNN's features did not change with it and
                               # image ACT reached it in 14% of rollouts (6% success); at 50 it
                               # is 12 pixels and ACT succeeds in 63% (reports/throughput)
    mesh_detail: 0.25          # decimated arm meshes drawn, physics byte-identical: a frame
                               # costs about half; models trained on full meshes score the
                               # same on these frames (reports/throughput, issue 25)

policy:
  backbone:
    widths: [16, 32, 64, 128]    # a quarter of torchvision's: GC-ACT 176-196 samples/s and
                                 # HACT-Vq 11-16 ms per step, where 32-256 measured 92-103
                                 # samples/s and 15-21 ms, on the targets' edges
    norm: group                  # from scratch: GroupNorm (diffusion_policy), batch-independent
  augment:
    kind: shift                  # DrQ's random shift: the same 6 tokens in training and eval
    shift_pad: 4                 # up to +-4 px (DrQ: 4 at 84x84)
    crop_fraction: 0.9

models:
  hact_vq:
    vq:
      revive_until: 1800       # half the steps, as the default's 900 of 1800

high:
  image_encoder: shared        # one CNN pass per control step; train_to runs no CNN

train_gcact:
  steps: 3600                  # 115k samples: between ACT's sim run (2000 epochs of 40
                               # samples, 80k) and the HACT authors' (2500 of 50, 125k); a CNN
                               # from scratch needs more than the state models' 57.6k, and the
                               # narrow ResNet trains them in the time 32-256 took for 1800
  backbone_lr: 0.001           # from scratch: the CNN at the transformer's lr (diffusion_policy);
                               # ACT's lower backbone lr is for a pretrained ResNet

evaluate:
  # selection: the default's rule. On this preset's tuning seeds no rule met the time goals and
  # the rules' success differed by no resolved margin; over both inputs' datasets the selection
  # study's criterion keeps the default's (studies/selection/README.md, "One rule for every input")
  vector_env: async            # a frame costs ~10 ms of CPU: 50 envs step in 256 ms in
                               # subprocesses on 2 cores, 541 ms in one process
