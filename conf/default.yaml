# The main job's settings (`make repro`): composed into params.yaml by
#   hactvq config compose default -o params.yaml
# Every experiment setting lives here; nothing has a default in code.
experiment:
  name: hactvq                 # MLflow experiment
  seed: 0
  device: auto                 # auto: cuda when available, else cpu
  torch_threads: 2
  tasks: [transfer_cube]
  dists: [uniform, normal]
  models: [act, hact_vq]
  variants: [act, hact_vq_argmax, hact_vq]

tracking:
  enabled: true
  n_videos: 2

sim:
  obs_type: state              # state: qpos + env_state; image: cameras + qpos
  cameras: [top]
  image_height: 120
  image_width: 160
  render:                      # demos and rollouts must render identically
    shadows: false
    multisamples: 0
  hold_steps: 20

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
  n_episodes: 50
  seed: 0
  max_attempts_factor: 1.5
  n_workers: 2

label_time:
  bin_size: 10
  n_bins: 60
