# The training budget screen of the `image_table` study (`hactvq budget run`,
# src/hactvq/budget_screen.py): ACT on each task's constant-speed demonstrations, trained at
# each candidate train_gcact.steps and rolled out on the tuning seeds. Everything else is the
# study's: the same demonstrations (restored from DVC's run cache), observations and recipe.
defaults:
  - image_table
  - _self_

experiment:
  dists: [const]
  models: [act]
  high_models: []
  argmax_models: []
  paper_rule_models: []
  more_seeds:
    train_seeds: []
    dists: []
    models: []
    high_models: []
    argmax_models: []
    paper_rule_models: []
