#!/bin/bash
# One closed-loop cell of an image preset candidate, outside DVC: conf/image.yaml with
# overrides, transfer_cube with uniform speeds, its demos, ACT trained once, N rollouts.
#
#   scripts/closed_loop_image.sh WORKDIR 'PYTHON_DICT_OF_OVERRIDES'
#
# The rows of reports/throughput/README.md ("Images: the closed loop") other than the study's
# came from (each also with "models.hact_vq.vq.revive_until": 900; 30 rollouts by default):
#   closed_loop_image.sh /tmp/diag/dc5    '{"train_gcact.steps": 1800, "sim.render.fovy": {},
#                                           "policy.backbone.dilation": True}'
#   closed_loop_image.sh /tmp/diag/fovy50 '{"train_gcact.steps": 1800}'
# Then
#   python scripts/probe_image.py WORKDIR    (does the policy read the image?)
set -euo pipefail
if [ $# -ne 2 ]; then
  echo "usage: $0 WORKDIR 'PYTHON_DICT_OF_OVERRIDES'" >&2
  exit 2
fi
work=$1; over=$2
repo=$(cd "$(dirname "$0")/.." && pwd)
python=${PYTHON:-$repo/.venv/bin/python}
export MUJOCO_GL=${MUJOCO_GL:-egl}
mkdir -p "$work" && cd "$work"
"$python" - "$over" "$repo/conf" <<'PY'
import ast, sys
from pathlib import Path
import yaml
from hactvq.config import compose_profile, validate
raw = compose_profile("image", Path(sys.argv[2]))
over = {"tracking.enabled": False, "evaluate.episodes": 30, **ast.literal_eval(sys.argv[1])}
for dotted, value in over.items():
    *parents, key = dotted.split(".")
    node = raw
    for part in parents:
        node = node[part]
    node[key] = value
validate(raw)
Path("params.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
PY
keys=(--task transfer_cube --dist uniform)
"$python" "$repo/stages/generate_demos.py" "${keys[@]}"
"$python" "$repo/stages/label_time.py" "${keys[@]}"
"$python" "$repo/stages/train_gcact.py" "${keys[@]}" --model act --train-seed 0
"$python" "$repo/stages/evaluate.py" "${keys[@]}" --model act --train-seed 0 --variant act
"$python" -c "import json; d = json.load(open('reports/eval/transfer_cube-uniform-act-s0.json'));
print('success', d['success_rate'], 'max reward of failures', d['failure_max_reward'])"
