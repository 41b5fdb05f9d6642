"""The `hactvq` command: the user-facing tools beside the DVC pipeline.

  hactvq config check [FILE]            validate a params file: `ok`, or the error (exit 2)
  hactvq config compose PROFILE [-o F]  compose a preset of conf/ into a params file
  hactvq experts --tasks ... --speeds ... --episodes N [--json]
                                        scripted-expert success table
  hactvq bench [--json]                 training and inference speed of every model
"""

from __future__ import annotations

import argparse
import json
import sys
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
    )
    if args.output:
        dump_params(raw, args.output)
        text = Path(args.output).read_text()
        Path(args.output).write_text(header + text)
        print(f"wrote {args.output}")
    else:
        sys.stdout.write(header + dumps_params(raw))
    return 0


def _csv(kind: type) -> object:
    def parse(s: str) -> list:
        return [kind(x) for x in s.split(",") if x]

    return parse


def _experts(args: argparse.Namespace) -> int:
    from hactvq.envs.experts import run_experts_table

    try:
        rows = run_experts_table(args.tasks, args.speeds, args.episodes, args.seed)
    except ValueError as e:
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"scripted experts, {args.episodes} seeded episodes per cell")
    for col in ("task", "speed", "episodes", "successes", "rate"):
        table.add_column(col, justify="right")
    for r in rows:
        rate = r["successes"] / r["episodes"]
        table.add_row(r["task"], f"{r['speed']:g}", str(r["episodes"]), str(r["successes"]),
                      f"{rate:.0%}")
    Console().print(table)
    return 0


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

    ex = sub.add_parser("experts", help="success table of the scripted experts")
    ex.add_argument("--tasks", type=_csv(str), required=True, help="comma-separated task names")
    ex.add_argument("--speeds", type=_csv(float), required=True, help="comma-separated speeds")
    ex.add_argument("--episodes", type=int, required=True)
    ex.add_argument("--seed", type=int, default=0, help="first episode seed")
    ex.add_argument("--json", action="store_true")
    ex.set_defaults(func=_experts)

    b = sub.add_parser("bench", help="training samples/s, memory and inference latency")
    b.add_argument("--json", action="store_true")
    b.add_argument("--quick", action="store_true", help="fewer timed steps (for tests)")
    b.set_defaults(func=_bench)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
