# The `frame_sampling` study: the default profile's uniform column trained with frames drawn
# uniformly over all frames (a slow demonstration weighs up to 2.5x a fast one) instead of an
# episode first. Compared with the default profile (episode sampling) in studies/README.md.
defaults:
  - default
  - _self_

experiment:
  dists: [uniform]

train_gcact:
  sampling: frame

train_to:
  sampling: frame
