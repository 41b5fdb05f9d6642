"""The `hactvq` command: the user-facing tools beside the DVC pipeline.

  hactvq config check [FILE]            validate a params file: `ok`, or the error (exit 2)
  hactvq config compose PROFILE [-o F]  compose a preset of conf/ into a params file
  hactvq experts --tasks t1,t2 --speeds 0.5,2.0 --episodes N [--json]
                                        scripted-expert success table
  hactvq eval --task T --dist D --model M --train-seed S [--variant V] [-o F] [k=v ...]
                                        evaluate a trained model with other evaluate.*
                                        settings, beside the pipeline (its outputs untouched)
  hactvq study run NAME [--keep-going]  run the preset conf/NAME.yaml as a study in its own
                                        worktree (.studies/NAME), results in studies/NAME/
  hactvq study collect NAME             copy a study's results so far into studies/NAME/
  hactvq study status NAME              evaluations done / total of a study
  hactvq study compare DIR... [--dists D ...]
                                        seed means of folders of eval JSON, side by side
  hactvq bench [--json] [--params F]    training and inference speed of every model
  hactvq sim-bench [--json]             demo generation speed against the raw MuJoCo loop
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from hactvq.config import (
    ConfigError,
    compose_profile,
    dump_params,
    dumps_params,
    load_params,
    validate,
)
from hactvq.io import write_json
from hactvq.paths import Paths


def _config_check(args: argparse.Namespace) -> int:
    try:
        load_params(args.file)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print("ok")
    return 0


def _config_compose(args: argparse.Namespace) -> int:
    try:
        raw = compose_profile(args.profile, args.conf_dir)
        validate(raw, source=f"profile {args.profile}")
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    header = (
        f"# Composed from conf/{args.profile}.yaml by `hactvq config compose {args.profile}`.\n"
        "# The comment above each key is its description in src/hactvq/config.py.\n"
    )
    if args.output:
        dump_params(raw, args.output, header)
        print(f"wrote {args.output}")
    else:
        sys.stdout.write(header + dumps_params(raw))
    return 0


def _experts(args: argparse.Namespace) -> int:
    from hactvq.envs.experts import main_experts

    return _guarded(main_experts, args.rest)


def _sim_bench(args: argparse.Namespace) -> int:
    from hactvq.envs.bench import main_bench

    return _guarded(main_bench, args.rest)


def _guarded(fn, argv: list[str]) -> int:
    """Bad input to a tool is one line on stderr and exit status 2, not a traceback."""
    try:
        return int(fn(argv))
    except ValueError as e:
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2


def _eval(args: argparse.Namespace) -> int:
    """Rollouts of a model the pipeline trained, under `evaluate.*` overrides, to `-o`."""
    from hactvq.experiment.evaluate import evaluate  # torch and MuJoCo: only when evaluating

    stray = [o for o in args.overrides if not o.startswith("evaluate.")]
    if stray:
        print(f"error: only evaluate.* settings may change here, got {stray}", file=sys.stderr)
        return 2
    try:
        # its videos would be thrown away: record none, replay no failure
        p = load_params(args.params, [*args.overrides, "tracking.n_videos=0",
                                      "tracking.n_failure_videos=0"])  # fmt: skip
        paths = Paths(args.task, args.dist, args.model, args.variant or args.model,
                      args.train_seed)  # fmt: skip
        with tempfile.TemporaryDirectory() as videos:
            summary, runtime, _ = evaluate(p, paths, Path(videos))
    except ValueError as e:
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    record = {**summary, "train_seed": args.train_seed, "overrides": list(args.overrides),
              "evaluate": p.evaluate.model_dump(mode="json"), "runtime": runtime}  # fmt: skip
    if args.output:
        write_json(args.output, record)
    rate, cost = summary["success_rate"], summary["time_cost_mean"]
    print(f"{paths.eval_cell}: success {rate:.0%}, time cost "
          f"{'-' if cost is None else f'{cost:.1f}'} steps")  # fmt: skip
    return 0


def _stability_table(args: argparse.Namespace) -> int:
    from hactvq.evaluation.stability import stability_table

    try:
        print(stability_table(Path(args.root)))
    except (ValueError, KeyError, json.JSONDecodeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


def _study(args: argparse.Namespace) -> int:
    from hactvq.study import Study, collect, compare, progress, repo_root, run_study

    try:
        if args.action == "compare":
            print(compare([Path(d) for d in args.eval_dirs], args.dists))
            return 0
        if args.action == "run":
            return run_study(args.name, keep_going=args.keep_going)
        study = Study(args.name, repo_root())
        if not (study.workspace / "params.yaml").is_file():
            raise ValueError(f"study {args.name!r} has no workspace {study.workspace}: "
                             f"run `hactvq study run {args.name}` first")  # fmt: skip
        if args.action == "collect":
            collect(study)
        state = progress(study)
    except ValueError as e:  # ConfigError included
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    print(f"study {args.name}: {state['done']}/{state['total']} evaluations")
    for cell in state["missing"]:
        print(f"  missing {cell}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from hactvq.bench import run_bench

    rows = run_bench(args.params, quick=args.quick)
    if args.json:
        print(json.dumps(rows, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hactvq", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)

    cfg = sub.add_parser("config", help="validate or compose params files")
    cfg_sub = cfg.add_subparsers(dest="action", required=True)
    check = cfg_sub.add_parser("check", help="validate a params file")
    check.add_argument("file", nargs="?", default="params.yaml")
    check.set_defaults(func=_config_check)
    comp = cfg_sub.add_parser("compose", help="compose a conf/ preset into a params file")
    comp.add_argument("profile", help="smoke, default or paper")
    comp.add_argument("-o", "--output", help="write here instead of stdout")
    comp.add_argument("--conf-dir", default="conf")
    comp.set_defaults(func=_config_compose)

    ex = sub.add_parser("experts", add_help=False,
                        help="success table of the scripted experts (see `experts --help`)")
    ex.set_defaults(func=_experts, passthrough=True)

    sb = sub.add_parser("sim-bench", add_help=False,
                        help="demo generation steps/s against the raw MuJoCo loop")
    sb.set_defaults(func=_sim_bench, passthrough=True)

    ev = sub.add_parser("eval", help="evaluate a trained model under other evaluate.* settings")
    for key in ("task", "dist", "model"):
        ev.add_argument(f"--{key}", required=True)
    ev.add_argument("--train-seed", type=int, required=True)
    ev.add_argument("--variant", help="default: the model; hact_vq_argmax for argmax codes")
    ev.add_argument("--params", default="params.yaml")
    ev.add_argument("-o", "--output", help="write the eval JSON here")
    ev.add_argument("overrides", nargs="*", help="evaluate.* overrides, e.g. evaluate.seed=200000")
    ev.set_defaults(func=_eval)

    st = sub.add_parser("stability-table",
                        help="markdown table of a study: <recipe>/<setting>-<dist>-s<seed>.json")
    st.add_argument("root")
    st.set_defaults(func=_stability_table)

    sd = sub.add_parser("study", help="run, collect or inspect a study (conf/NAME.yaml)")
    sd_sub = sd.add_subparsers(dest="action", required=True)
    for action, text in (("run", "prepare the worktree, dvc repro, collect"),
                         ("collect", "copy the results so far into studies/NAME/"),
                         ("status", "evaluations done / total")):  # fmt: skip
        a = sd_sub.add_parser(action, help=text)
        a.add_argument("name", help="the preset conf/NAME.yaml")
        if action == "run":
            a.add_argument("--keep-going", action="store_true",
                           help="dvc repro --keep-going: run what does not depend on a failure")
        a.set_defaults(func=_study)
    cmp_ = sd_sub.add_parser("compare", help="seed means of several folders of eval JSON")
    cmp_.add_argument("eval_dirs", nargs="+", help="e.g. reports/eval studies/NAME/reports/eval")
    cmp_.add_argument("--dists", nargs="*", help="only these speed distributions")
    cmp_.set_defaults(func=_study)

    b = sub.add_parser("bench", help="training samples/s, memory and inference latency")
    b.add_argument("--json", action="store_true")
    b.add_argument("--params", default="params.yaml",
                   help="the settings to time, e.g. a study's .studies/NAME/params.yaml")
    b.add_argument("--quick", action="store_true", help="fewer timed steps (for tests)")
    b.set_defaults(func=_bench)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)
    if getattr(args, "passthrough", False):
        args.rest = rest  # the tool parses its own flags
    elif rest:
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
