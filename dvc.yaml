# The pipeline: generate_demos -> label_time -> train_gcact -> encode_codes -> train_to -> evaluate
# -> report. Each stage lists the params it reads and the library code it imports. What only
# affects logging (experiment.name, tracking.*, src/hactvq/tracking.py) is deliberately not
# declared, so changing it reruns nothing. Every stage writes two JSON files: its results
# (reports/metrics, reports/eval: the same bytes on every rerun) and its runtime record
# (reports/runtime: wall time, throughput, latency, MLflow run id, which differ run to run).
# They are cached outputs, not metrics: `dvc metrics show` and `dvc exp show` show the report's
# compact summary, reports/summary.json (success, its interval and the time cost of every task x
# dist x variant), and `dvc plots show` the learning curves (plots: at the end). Cached, not
# `cache: false`: DVC keeps no run cache of a stage with an uncached output that is neither a
# metric nor a plot (treeverse/dvc#8738), and the run cache is what restores a trained model
# when a sweep returns to a params value or a study's worktree meets a stage that ran before.
# Only the report's outputs are git-tracked (cache: false); the detail is in DVC's cache and,
# for a study, copied into studies/<name>/ by `hactvq study collect`.
stages:
  generate_demos:
    matrix:
      task: ${experiment.tasks}
      dist: ${experiment.dists}
    cmd: python stages/generate_demos.py --task ${item.task} --dist ${item.dist}
    deps:
      - stages/generate_demos.py
      - src/hactvq/__init__.py
      - src/hactvq/envs
      - src/hactvq/data/demos.py
      - src/hactvq/data/store.py
      - src/hactvq/config.py
      - src/hactvq/task_registry.py
      - src/hactvq/registry.py
      - src/hactvq/stage.py
      - src/hactvq/paths.py
      - src/hactvq/io.py
    params:
      - sim
      - generate_demos.n_episodes.${item.task}
      - generate_demos.seed
      - generate_demos.max_attempts_factor
      - generate_demos.n_workers
      - speed_dists.${item.dist}
    outs:
      - data/demos/${item.task}-${item.dist}.zarr
      - reports/metrics/generate_demos/${item.task}-${item.dist}.json
      - reports/runtime/generate_demos/${item.task}-${item.dist}.json

  label_time:
    matrix:
      task: ${experiment.tasks}
      dist: ${experiment.dists}
    cmd: python stages/label_time.py --task ${item.task} --dist ${item.dist}
    deps:
      - stages/label_time.py
      - src/hactvq/__init__.py
      - data/demos/${item.task}-${item.dist}.zarr
      - src/hactvq/data/labels.py
      - src/hactvq/data/store.py
      - src/hactvq/reporting/figures.py
      - src/hactvq/config.py
      - src/hactvq/task_registry.py
      - src/hactvq/registry.py
      - src/hactvq/stage.py
      - src/hactvq/paths.py
      - src/hactvq/io.py
    params:
      - label_time
    outs:
      - data/labeled/${item.task}-${item.dist}.zarr
      - reports/figures/speeds-${item.task}-${item.dist}.png
      - reports/metrics/label_time/${item.task}-${item.dist}.json
      - reports/runtime/label_time/${item.task}-${item.dist}.json

  train_gcact: &train_gcact
    matrix:
      task: ${experiment.tasks}
      dist: ${experiment.dists}
      model: ${experiment.models}
      seed: ${experiment.train_seeds}
    cmd: >-
      python stages/train_gcact.py --task ${item.task} --dist ${item.dist} --model ${item.model}
      --train-seed ${item.seed}
    deps:
      - stages/train_gcact.py
      - src/hactvq/__init__.py
      - data/labeled/${item.task}-${item.dist}.zarr
      - src/hactvq/experiment/common.py
      - src/hactvq/experiment/train.py
      - src/hactvq/models
      - src/hactvq/training
      - src/hactvq/data/dataset.py
      - src/hactvq/data/stats.py
      - src/hactvq/data/store.py
      - src/hactvq/config.py
      - src/hactvq/task_registry.py
      - src/hactvq/registry.py
      - src/hactvq/stage.py
      - src/hactvq/paths.py
      - src/hactvq/io.py
    params:
      - experiment.device
      - experiment.torch_threads
      - sim.obs_type
      - sim.cameras
      - sim.image_height
      - sim.image_width
      - policy
      - models.${item.model}
      - train_gcact
    outs:
      # the finished model, what hactvq.load_policy reads: weights and config
      # (models/pretrained.py); its resumable checkpoints are kept apart, not a DVC output
      - models/${item.task}-${item.dist}-${item.model}-s${item.seed}/gcact.safetensors
      - models/${item.task}-${item.dist}-${item.model}-s${item.seed}/gcact.json
      - reports/metrics/train_gcact/${item.task}-${item.dist}-${item.model}-s${item.seed}.json
      - reports/runtime/train_gcact/${item.task}-${item.dist}-${item.model}-s${item.seed}.json
      - reports/curves/train_gcact/train/${item.task}-${item.dist}-${item.model}-s${item.seed}.json
      - reports/curves/train_gcact/val/${item.task}-${item.dist}-${item.model}-s${item.seed}.json

  # Each `*_more_seeds` group is the stage above it over experiment.more_seeds: more training
  # seeds for a sub-matrix (DVC expands a matrix as a full product and cannot filter it).
  train_gcact_more_seeds:
    <<: *train_gcact
    matrix:
      task: ${experiment.tasks}
      dist: ${experiment.more_seeds.dists}
      model: ${experiment.more_seeds.models}
      seed: ${experiment.more_seeds.train_seeds}

  encode_codes: &encode_codes
    matrix:
      task: ${experiment.tasks}
      dist: ${experiment.dists}
      model: ${experiment.models}
      seed: ${experiment.train_seeds}
    cmd: >-
      python stages/encode_codes.py --task ${item.task} --dist ${item.dist} --model ${item.model}
      --train-seed ${item.seed}
    deps:
      - stages/encode_codes.py
      - src/hactvq/__init__.py
      - data/labeled/${item.task}-${item.dist}.zarr
      - models/${item.task}-${item.dist}-${item.model}-s${item.seed}/gcact.safetensors
      - models/${item.task}-${item.dist}-${item.model}-s${item.seed}/gcact.json
      - src/hactvq/experiment/common.py
      - src/hactvq/experiment/encode.py
      - src/hactvq/reporting/episode.py
      - src/hactvq/reporting/metrics.py
      - src/hactvq/data/labels.py
      - src/hactvq/models
      - src/hactvq/training
      - src/hactvq/data/dataset.py
      - src/hactvq/data/store.py
      - src/hactvq/config.py
      - src/hactvq/task_registry.py
      - src/hactvq/registry.py
      - src/hactvq/stage.py
      - src/hactvq/paths.py
      - src/hactvq/io.py
    params:
      - sim.obs_type
      - sim.cameras
      - sim.image_height
      - sim.image_width
      - policy
      - models.${item.model}
      - high.image_encoder
      - encode_codes
    outs:
      - data/codes/${item.task}-${item.dist}-${item.model}-s${item.seed}.zarr
      - reports/metrics/encode_codes/${item.task}-${item.dist}-${item.model}-s${item.seed}.json
      - reports/runtime/encode_codes/${item.task}-${item.dist}-${item.model}-s${item.seed}.json

  encode_codes_more_seeds:
    <<: *encode_codes
    matrix:
      task: ${experiment.tasks}
      dist: ${experiment.more_seeds.dists}
      model: ${experiment.more_seeds.models}
      seed: ${experiment.more_seeds.train_seeds}

  # The high level exists for the hierarchical models only (experiment.high_models).
  train_to: &train_to
    matrix:
      task: ${experiment.tasks}
      dist: ${experiment.dists}
      model: ${experiment.high_models}
      seed: ${experiment.train_seeds}
    cmd: >-
      python stages/train_to.py --task ${item.task} --dist ${item.dist} --model ${item.model}
      --train-seed ${item.seed}
    deps:
      - stages/train_to.py
      - src/hactvq/__init__.py
      - data/labeled/${item.task}-${item.dist}.zarr
      - data/codes/${item.task}-${item.dist}-${item.model}-s${item.seed}.zarr
      - src/hactvq/experiment/common.py
      - src/hactvq/experiment/train.py
      - src/hactvq/models
      - src/hactvq/training
      - src/hactvq/data/dataset.py
      - src/hactvq/data/stats.py
      - src/hactvq/data/store.py
      - src/hactvq/config.py
      - src/hactvq/task_registry.py
      - src/hactvq/registry.py
      - src/hactvq/stage.py
      - src/hactvq/paths.py
      - src/hactvq/io.py
    params:
      - experiment.device
      - experiment.torch_threads
      - sim.obs_type
      - sim.cameras
      - sim.image_height
      - sim.image_width
      - policy
      - models.${item.model}
      - high
      - label_time
      - train_to
    outs:
      - models/${item.task}-${item.dist}-${item.model}-s${item.seed}/high.safetensors
      - models/${item.task}-${item.dist}-${item.model}-s${item.seed}/high.json
      - reports/metrics/train_to/${item.task}-${item.dist}-${item.model}-s${item.seed}.json
      - reports/runtime/train_to/${item.task}-${item.dist}-${item.model}-s${item.seed}.json
      - reports/curves/train_to/train/${item.task}-${item.dist}-${item.model}-s${item.seed}.json
      - reports/curves/train_to/val/${item.task}-${item.dist}-${item.model}-s${item.seed}.json

  train_to_more_seeds:
    <<: *train_to
    matrix:
      task: ${experiment.tasks}
      dist: ${experiment.more_seeds.dists}
      model: ${experiment.more_seeds.high_models}
      seed: ${experiment.more_seeds.train_seeds}

  # Each trained model as it is meant to run (HACT-Vq: with TO). The model directory holds
  # gcact.safetensors + gcact.json and, for hierarchical models, high.safetensors +
  # high.json, which the policy is loaded from (hactvq.load_policy).
  evaluate: &evaluate
    matrix:
      task: ${experiment.tasks}
      dist: ${experiment.dists}
      model: ${experiment.models}
      seed: ${experiment.train_seeds}
    cmd: >-
      python stages/evaluate.py --task ${item.task} --dist ${item.dist} --model ${item.model}
      --train-seed ${item.seed} --variant ${item.model}
    deps: &evaluate_deps
      - stages/evaluate.py
      - src/hactvq/__init__.py
      - data/demos/${item.task}-${item.dist}.zarr
      - models/${item.task}-${item.dist}-${item.model}-s${item.seed}
      - src/hactvq/experiment/common.py
      - src/hactvq/experiment/evaluate.py
      - src/hactvq/reporting/episode.py
      - src/hactvq/data/labels.py
      - src/hactvq/training/device.py
      - src/hactvq/evaluation/rollout.py
      - src/hactvq/evaluation/rollout_env.py
      - src/hactvq/reporting/metrics.py
      - src/hactvq/evaluation/video.py
      - src/hactvq/envs
      - src/hactvq/models
      - src/hactvq/training/checkpoint.py
      - src/hactvq/data/store.py
      - src/hactvq/config.py
      - src/hactvq/task_registry.py
      - src/hactvq/registry.py
      - src/hactvq/stage.py
      - src/hactvq/paths.py
      - src/hactvq/io.py
    params:
      - evaluate
    outs:
      - reports/eval/${item.task}-${item.dist}-${item.model}-s${item.seed}.json
      - reports/runtime/evaluate/${item.task}-${item.dist}-${item.model}-s${item.seed}.json

  evaluate_more_seeds:
    <<: *evaluate
    matrix:
      task: ${experiment.tasks}
      dist: ${experiment.more_seeds.dists}
      model: ${experiment.more_seeds.models}
      seed: ${experiment.more_seeds.train_seeds}

  # HACT-Vq (w/o TO): the same trained model with argmax codes.
  evaluate_argmax: &evaluate_argmax
    matrix:
      task: ${experiment.tasks}
      dist: ${experiment.dists}
      model: ${experiment.argmax_models}
      seed: ${experiment.train_seeds}
    cmd: >-
      python stages/evaluate.py --task ${item.task} --dist ${item.dist} --model ${item.model}
      --train-seed ${item.seed} --variant ${item.model}_argmax
    deps: *evaluate_deps
    params:
      - evaluate
    outs:
      - reports/eval/${item.task}-${item.dist}-${item.model}_argmax-s${item.seed}.json
      - reports/runtime/evaluate/${item.task}-${item.dist}-${item.model}_argmax-s${item.seed}.json

  evaluate_argmax_more_seeds:
    <<: *evaluate_argmax
    matrix:
      task: ${experiment.tasks}
      dist: ${experiment.more_seeds.dists}
      model: ${experiment.more_seeds.argmax_models}
      seed: ${experiment.more_seeds.train_seeds}

  # HACT-Vq (paper's rule): the same trained model, its TO keeping the least expected time
  # among all N samples (the paper's Sec. IV-B) in place of evaluate.selection's rule; every
  # other evaluate setting as params say (models/policy.py: paper_rule_settings).
  evaluate_paper_rule: &evaluate_paper_rule
    matrix:
      task: ${experiment.tasks}
      dist: ${experiment.dists}
      model: ${experiment.paper_rule_models}
      seed: ${experiment.train_seeds}
    cmd: >-
      python stages/evaluate.py --task ${item.task} --dist ${item.dist} --model ${item.model}
      --train-seed ${item.seed} --variant ${item.model}_paper
    deps: *evaluate_deps
    params:
      - evaluate
    outs:
      - reports/eval/${item.task}-${item.dist}-${item.model}_paper-s${item.seed}.json
      - reports/runtime/evaluate/${item.task}-${item.dist}-${item.model}_paper-s${item.seed}.json

  evaluate_paper_rule_more_seeds:
    <<: *evaluate_paper_rule
    matrix:
      task: ${experiment.tasks}
      dist: ${experiment.more_seeds.dists}
      model: ${experiment.more_seeds.paper_rule_models}
      seed: ${experiment.more_seeds.train_seeds}

  report:
    cmd: python stages/report.py
    deps:
      - stages/report.py
      - src/hactvq/__init__.py
      - reports/eval
      - reports/metrics
      - reports/runtime
      - reports/figures
      - reports/curves
      - data/codes
      - src/hactvq/reporting/report.py
      - src/hactvq/reporting/loading.py
      - src/hactvq/reporting/markdown.py
      - src/hactvq/reporting/tables.py
      - src/hactvq/reporting/comparisons.py
      - src/hactvq/reporting/claim.py
      - src/hactvq/reporting/beside.py
      - src/hactvq/reporting/stability.py
      - src/hactvq/reporting/report_figures.py
      - src/hactvq/reporting/summary.py
      - src/hactvq/reporting/paired.py
      - src/hactvq/reporting/protocol.py
      - src/hactvq/reporting/metrics.py
      - src/hactvq/reporting/episode.py
      - src/hactvq/data/labels.py
      - src/hactvq/config.py
      - src/hactvq/task_registry.py
      - src/hactvq/task_labels.py
      - src/hactvq/registry.py
      - src/hactvq/paths.py
      - src/hactvq/reporting/figures.py
      - src/hactvq/data/store.py
      - src/hactvq/stage.py
      - src/hactvq/io.py
    params:
      - experiment.tasks
      - experiment.dists
      - experiment.models
      - experiment.argmax_models
      - experiment.paper_rule_models
      - experiment.train_seeds
      - experiment.more_seeds
      - report
    outs:
      - reports/README.md:
          cache: false
      - reports/report_figures:
          cache: false
      - reports/plots:
          cache: false
      - reports/report_runtime.json:
          cache: false
    metrics:
      - reports/summary.json:
          cache: false

# `dvc plots show`: one figure per level and loss, every run of the sweep a line (the report
# gathers the training stages' curve files, reports/curves/<stage>/{train,val}/<run>.json, into
# reports/plots/: DVC overlays several files only when each is listed here). Template:
# .dvc/plots/runs.json, the linear plot coloured by run, log loss axis.
plots:
  - reports/plots/train_gcact-train_loss.json:
      template: runs
      x: step
      y: train_loss
      title: "Low level (train_gcact): training loss"
      x_label: optimizer step
      y_label: training loss (mean over the log window)
  - reports/plots/train_gcact-val_loss.json:
      template: runs
      x: step
      y: val_loss
      title: "Low level (train_gcact): validation loss"
      x_label: optimizer step
      y_label: validation loss (fixed held-out samples)
  - reports/plots/train_to-train_loss.json:
      template: runs
      x: step
      y: train_loss
      title: "High level (train_to): training loss"
      x_label: optimizer step
      y_label: training loss (mean over the log window)
  - reports/plots/train_to-val_loss.json:
      template: runs
      x: step
      y: val_loss
      title: "High level (train_to): validation loss"
      x_label: optimizer step
      y_label: validation loss (fixed held-out samples)
