# The whole DAG in minutes: what the end-to-end test runs.
defaults:
  - default
  - _self_

experiment:
  dists: [uniform]

tracking:
  n_videos: 1

generate_demos:
  n_episodes: 4
  n_workers: 1
