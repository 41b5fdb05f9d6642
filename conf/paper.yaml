# The paper's experiment: all tasks, distributions and models, images, paper-sized networks.
# For a GPU machine.
defaults:
  - default
  - _self_

experiment:
  tasks: [transfer_cube, insertion, cube_stack, cube_drop]
  dists: [const, uniform, normal, bimodal]
  models: [act, act_vq, hact, hact_vq]
  variants: [act, act_vq, hact, hact_vq_argmax, hact_vq]

sim:
  obs_type: image
  cameras: [top]
  image_height: 240
  image_width: 320

generate_demos:
  n_episodes: 100
  n_workers: 8

label_time:
  bin_size: 2
  n_bins: 300
