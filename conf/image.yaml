# The CPU image preset, and the `image` study of issue 12 (`make study NAME=image`): the
# paper's observations (GC-ACT: one camera image and the joint positions; TO-Transformer: the
# image only) on 2 cores, transfer_cube with mixed speeds, ACT against HACT-Vq (with and
# without TO), 100 demonstrations and 50 rollouts per cell, as the default profile.
#
# The image settings below are reasoned guesses, not measurements: on a quiet machine,
# reports/throughput/screen_image.py measures the candidates (resolution, cameras, backbone
# widths, norm, augmentation, the high level's image encoder), and
# `hactvq bench --preset image` shows this preset's figures beside the issue's targets
# (HACT-Vq <= 20 ms per control step, GC-ACT training >= 100 samples/s).
defaults:
  - default
  - _self_

experiment:
  train_seeds: [0]             # one seed: the study's 3-hour budget on 2 cores (issue 12)
  tasks: [transfer_cube]
  dists: [uniform, normal]
  models: [act, hact_vq]
  high_models: [hact_vq]
  argmax_models: [hact_vq]     # HACT-Vq (w/o TO)

sim:
  obs_type: image
  cameras: [top]               # ACT's sim tasks train on the top camera alone
  image_height: 60             # 480x640 / 8, the camera's 3:4; a 2x3 feature map (6 tokens),
  image_width: 80              # as the 64x80 that trained image ACT 3x faster than 120x160

policy:
  backbone:
    widths: [32, 64, 128, 256]   # half torchvision's: about a quarter of the convolutions' cost
    norm: group                  # from scratch: GroupNorm (diffusion_policy), batch-independent
  augment:
    kind: shift                  # DrQ's random shift: the same 6 tokens in training and eval
    shift_pad: 4                 # up to +-4 px (DrQ: 4 at 84x84)
    crop_fraction: 0.9

high:
  image_encoder: shared        # one CNN pass per control step; train_to runs no CNN

train_gcact:
  backbone_lr: 0.001           # from scratch: the CNN at the transformer's lr (diffusion_policy);
                               # ACT's lower backbone lr is for a pretrained ResNet
