# The pipeline: generate_demos -> label_time -> train_gcact -> encode_codes -> train_to -> evaluate
# -> report. Each stage lists the params it reads and the library code it imports. Settings that
# only affect logging (experiment.name, tracking.*) are deliberately not declared, so changing
# them reruns nothing.
stages:
  generate_demos:
    matrix:
      task: ${experiment.tasks}
      dist: ${experiment.dists}
    cmd: python stages/generate_demos.py --task ${item.task} --dist ${item.dist}
    deps:
      - stages/generate_demos.py
      - src/hactvq/envs
      - src/hactvq/data/demos.py
      - src/hactvq/data/store.py
      - src/hactvq/config.py
      - src/hactvq/stage.py
      - src/hactvq/io.py
    params:
      - sim
      - generate_demos
      - speed_dists.${item.dist}
    outs:
      - data/demos/${item.task}-${item.dist}.zarr
    metrics:
      - reports/metrics/generate_demos/${item.task}-${item.dist}.json:
          cache: false

  label_time:
    matrix:
      task: ${experiment.tasks}
      dist: ${experiment.dists}
    cmd: python stages/label_time.py --task ${item.task} --dist ${item.dist}
    deps:
      - stages/label_time.py
      - data/demos/${item.task}-${item.dist}.zarr
      - src/hactvq/data/labels.py
      - src/hactvq/data/store.py
      - src/hactvq/evaluation/figures.py
      - src/hactvq/config.py
      - src/hactvq/stage.py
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
