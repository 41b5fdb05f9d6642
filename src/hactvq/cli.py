"""The `hactvq` command: the user-facing tools beside the DVC pipeline.

  hactvq config check [FILE]            validate a params file: `ok`, or the error (exit 2)
  hactvq config compose PROFILE [-o F]  compose a preset of conf/ into a params file
  hactvq experts --tasks t1,t2 --speeds 0.5,2.0 --episodes N [--json]
                                        scripted-expert success table
  hactvq bench [--json]                 training and inference speed of every model
  hactvq sim-bench [--json]             demo generation speed against the raw MuJoCo loop
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from hactvq.config import (
    ConfigError,
    compose_profile,
    dump_params,
    dumps_params,
    load_params,
    validate,
)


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


def _bench(args: argparse.Namespace) -> int:
    from hactvq.bench import run_bench

    rows = run_bench(quick=args.quick)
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

    b = sub.add_parser("bench", help="training samples/s, memory and inference latency")
    b.add_argument("--json", action="store_true")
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
