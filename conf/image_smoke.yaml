# The whole DAG with camera images at tiny sizes, in minutes: what tests/test_e2e_image.py runs
# through `dvc repro` (the image counterpart of smoke.yaml).
defaults:
  - smoke
  - _self_

sim:
  obs_type: image
  cameras: [top]
  image_height: 32             # a 1x2 feature map: two image tokens
  image_width: 40

policy:
  backbone:
    widths: [8, 8, 16, 16]
    norm: group
  augment:
    kind: shift
    shift_pad: 2

high:
  image_encoder: shared        # the TO-Transformer reads the GC-ACT's stored image features
