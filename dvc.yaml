# The pipeline: generate_demos -> label_time -> train_gcact -> encode_codes -> train_to -> evaluate
# -> report. Each stage lists the params it reads and the library code it imports. What only
# affects logging (experiment.name, tracking.*, src/hactvq/tracking.py) is deliberately not
# declared, so changing it reruns nothing. Every stage writes two metrics files: its results
# (reports/metrics, reports/eval: the same bytes on every rerun) and its runtime record
# (reports/runtime: wall time, throughput, latency, MLflow run id, which differ run to run).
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
    metrics:
      - reports/metrics/generate_demos/${item.task}-${item.dist}.json:
          cache: false
      - reports/runtime/generate_demos/${item.task}-${item.dist}.json:
          cache: false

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
      - src/hactvq/evaluation/figures.py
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
      - reports/figures/speeds-${item.task}-${item.dist}.png:
          cache: false
    metrics:
      - reports/metrics/label_time/${item.task}-${item.dist}.json:
          cache: false
      - reports/runtime/label_time/${item.task}-${item.dist}.json:
          cache: false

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
      - models/${item.task}-${item.dist}-${item.model}-s${item.seed}/gcact.pt
    metrics:
      - reports/metrics/train_gcact/${item.task}-${item.dist}-${item.model}-s${item.seed}.json:
          cache: false
      - reports/runtime/train_gcact/${item.task}-${item.dist}-${item.model}-s${item.seed}.json:
          cache: false
    plots:
      - reports/curves/train_gcact/${item.task}-${item.dist}-${item.model}-s${item.seed}.json:
          cache: false
          x: step
          y: train_loss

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
      - models/${item.task}-${item.dist}-${item.model}-s${item.seed}/gcact.pt
      - src/hactvq/experiment/common.py
      - src/hactvq/experiment/encode.py
      - src/hactvq/evaluation/episode.py
      - src/hactvq/evaluation/metrics.py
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
      - encode_codes
    outs:
      - data/codes/${item.task}-${item.dist}-${item.model}-s${item.seed}.zarr
    metrics:
      - reports/metrics/encode_codes/${item.task}-${item.dist}-${item.model}-s${item.seed}.json:
          cache: false
      - reports/runtime/encode_codes/${item.task}-${item.dist}-${item.model}-s${item.seed}.json:
          cache: false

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
      - models/${item.task}-${item.dist}-${item.model}-s${item.seed}/high.pt
    metrics:
      - reports/metrics/train_to/${item.task}-${item.dist}-${item.model}-s${item.seed}.json:
          cache: false
      - reports/runtime/train_to/${item.task}-${item.dist}-${item.model}-s${item.seed}.json:
          cache: false
    plots:
      - reports/curves/train_to/${item.task}-${item.dist}-${item.model}-s${item.seed}.json:
          cache: false
          x: step
          y: train_loss

  train_to_more_seeds:
    <<: *train_to
    matrix:
      task: ${experiment.tasks}
      dist: ${experiment.more_seeds.dists}
      model: ${experiment.more_seeds.high_models}
      seed: ${experiment.more_seeds.train_seeds}

  # Each trained model as it is meant to run (HACT-Vq: with TO). The model directory holds
  # gcact.pt and, for hierarchical models, high.pt.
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
      - src/hactvq/evaluation/episode.py
      - src/hactvq/data/labels.py
      - src/hactvq/training/device.py
      - src/hactvq/evaluation/rollout.py
      - src/hactvq/evaluation/metrics.py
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
    metrics:
      - reports/eval/${item.task}-${item.dist}-${item.model}-s${item.seed}.json:
          cache: false
      - reports/runtime/evaluate/${item.task}-${item.dist}-${item.model}-s${item.seed}.json:
          cache: false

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
    metrics:
      - reports/eval/${item.task}-${item.dist}-${item.model}_argmax-s${item.seed}.json:
          cache: false
      - reports/runtime/evaluate/${item.task}-${item.dist}-${item.model}_argmax-s${item.seed}.json:
          cache: false

  evaluate_argmax_more_seeds:
    <<: *evaluate_argmax
    matrix:
      task: ${experiment.tasks}
      dist: ${experiment.more_seeds.dists}
      model: ${experiment.more_seeds.argmax_models}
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
      - data/codes
      - src/hactvq/evaluation/report.py
      - src/hactvq/evaluation/paired.py
      - src/hactvq/evaluation/metrics.py
      - src/hactvq/evaluation/episode.py
      - src/hactvq/data/labels.py
      - src/hactvq/config.py
      - src/hactvq/task_registry.py
      - src/hactvq/registry.py
      - src/hactvq/paths.py
      - src/hactvq/evaluation/figures.py
      - src/hactvq/data/store.py
      - src/hactvq/stage.py
      - src/hactvq/io.py
    params:
      - experiment.tasks
      - experiment.dists
      - experiment.models
      - experiment.argmax_models
      - experiment.train_seeds
      - experiment.more_seeds
      - report
    outs:
      - reports/README.md:
          cache: false
      - reports/report_figures:
          cache: false
    metrics:
      - reports/report_runtime.json:
          cache: false

# `dvc plots show`: the training curves of every run, one figure per level.
plots:
  - reports/curves/train_gcact:
      x: step
      y: [train_loss, val_loss]
  - reports/curves/train_to:
      x: step
      y: [train_loss, val_loss]
