# The `image_table` study (issue 30, `make study NAME=image_table`): the paper's Table I
# (Sec. V-B) in the paper's observation setting, on the CPU image preset (conf/image.yaml):
# every task x speed distribution x variant, ACT and HACT-Vq with three training seeds on the
# mixed speeds (uniform, normal) and one elsewhere, as the state `table` study, plus HACT-Vq
# under the paper's own selection rule on the same models. Rolled out on the report seeds.
defaults:
  - image
  - _self_

experiment:
  train_seeds: [0]
  tasks: [transfer_cube, insertion, cube_stack, cube_drop]
  dists: [const, uniform, normal, bimodal]  # Table I's order; each const dataset's demos and
                                           # ACT come back from the budget screen's run cache
  models: [act, act_vq, hact, hact_vq]
  high_models: [hact, hact_vq]
  argmax_models: [hact_vq]      # HACT-Vq (w/o TO)
  paper_rule_models: [hact_vq]  # HACT-Vq (paper's rule): min_pair_prob 0, evaluation only
  more_seeds:
    train_seeds: [1, 2]
    dists: [uniform, normal]
    models: [act, hact_vq]
    high_models: [hact_vq]
    argmax_models: [hact_vq]
    paper_rule_models: [hact_vq]

tracking:
  n_videos: 1
  n_failure_videos: 1

train_gcact:
  task_steps: {}               # every task at image.yaml's 3600 steps. The budget screen
                               # (studies/image_table_budget) found ACT learning only
                               # transfer_cube there, and at these steps the study's stage
                               # time is already about the issue's 30 hours: no larger budget
                               # fits (the screen's page projects each one's trainings)
