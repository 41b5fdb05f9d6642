"""The `hactvq` command: the user-facing tools beside the DVC pipeline.

hactvq config check [FILE]            validate a params file: `ok`, or the error (exit 2)
hactvq config compose PROFILE [-o F]  compose a preset of conf/ into a params file
hactvq experts --tasks t1,t2 --speeds 0.5,2.0 --episodes N [--json]
                                      scripted-expert success table
hactvq eval --task T --dist D --model M --train-seed S [--variant V] [-o F] [k=v ...]
                                      evaluate a trained model with other evaluate.*
                                      settings, beside the pipeline (its outputs untouched)
hactvq eval --policy DIR --task T --episodes N [--seed S] [--video F.mp4] [k=v ...]
                                      seeded rollouts of a policy directory on any task
hactvq exp-show [dvc exp show options]
                                      DVC experiments side by side: the changed params,
                                      then success and time cost of each variant
hactvq export --format lerobot|replay-buffer --store S --out DIR [--no-images]
                                      an episode store as a LeRobot dataset (v3.0) or a
                                      diffusion_policy replay buffer (zarr 2)
hactvq study run NAME [--keep-going] [--executor local|submitit]
                                      run the preset conf/NAME.yaml as a study in its own
                                      worktree (.studies/NAME), results in studies/NAME/;
                                      submitit: a job per dataset (Slurm), see the README
hactvq study collect NAME             copy a study's results so far into studies/NAME/
hactvq study status NAME              evaluations done / total of a study, time left
hactvq study compare DIR... [--dists D ...]
                                      seed means of folders of eval JSON, side by side
hactvq budget run --steps N [N ...] [--tasks T ...] [--preset NAME]
                                      a study's training budget per task: ACT/const at
                                      each budget on the tuning seeds (budget table|chosen)
hactvq bench [--json] [--levers [--compile]] [--params F | --preset NAME]
                                      training and inference speed of every model (image
                                      HACT-Vq beside issue 12's targets)
hactvq bench --rollouts [--max-steps N] [--params F | --preset NAME]
                                      an evaluation's rollouts one at a time and batched
hactvq bench screen-recipes RECIPES_JSON OUT [--params F] [--store S]
                                      training recipes: wall time and validation loss
hactvq bench screen-image OUT [CANDIDATES_JSON] [--store S --steps N]
                                      image preset candidates through the bench's cells
hactvq sim-bench [--json] [--preset NAME]
                                      demo generation speed against the raw MuJoCo loop, ms
                                      per gym-env step with and without the camera
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

from hactvq.config import (
    ConfigError,
    EvaluateConfig,
    compose_profile,
    dump_params,
    dumps_params,
    load_params,
    preflight,
    validate,
)
from hactvq.io import check_writable, one_line, os_error_line, write_json
from hactvq.paths import Paths


def _config_check(args: argparse.Namespace) -> int:
    try:
        preflight(load_params(args.file), args.file)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print("ok")
    return 0


def _config_compose(args: argparse.Namespace) -> int:
    try:
        if args.output:
            _refuse_tracked_params(Path(args.output), args.force)
            check_writable(args.output)
        raw = compose_profile(args.profile, args.conf_dir)
        validate(raw, source=f"profile {args.profile}")
    except ValueError as e:  # ConfigError included
        print(f"error: {one_line(e)}", file=sys.stderr)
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


def _refuse_tracked_params(out: Path, force: bool) -> None:
    """A preset composed over the git-tracked params.yaml and run would rewrite the committed
    results (reports/, dvc.lock) with its own: refused unless `--force`."""
    if force or not out.is_file():
        return
    tracked = (
        subprocess.run(
            ["git", "ls-files", "--error-unmatch", out.name], cwd=out.parent, capture_output=True
        ).returncode
        == 0
    )
    if tracked:
        raise ValueError(
            f"{out} is tracked by git: the committed results (reports/, dvc.lock) are its "
            "profile's; try a preset as a study (`hactvq study run NAME`: its own worktree, "
            "results in studies/NAME/), write elsewhere with -o, or --force to replace it"
        )


def _experts(args: argparse.Namespace) -> int:
    from hactvq.envs.experts import main_experts

    return _guarded(main_experts, args.rest)


def _exp_show(args: argparse.Namespace) -> int:
    from hactvq.exp_table import main_exp_show

    return _guarded(main_exp_show, args.rest)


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
    """Rollouts of a trained policy under `evaluate.*` overrides: a model of the pipeline
    (--dist --model --train-seed) or a policy directory (--policy), printed, and to `-o`."""
    stray = [o for o in args.overrides if not o.startswith(("evaluate.", "sim."))]
    if stray or (args.policy is None and any(o.startswith("sim.") for o in args.overrides)):
        print(
            f"error: only evaluate.* settings (and sim.* with --policy) may change here, got "
            f"{stray or args.overrides}",
            file=sys.stderr,
        )
        return 2
    try:
        for out in (args.output, args.video):  # before the rollouts, not after them
            if out:
                check_writable(out)
        summary, runtime, name = _run_eval(args)
    except ValueError as e:  # ConfigError, CheckpointError, PretrainedError included
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    record = {
        **summary,
        "train_seed": args.train_seed,
        "overrides": list(args.overrides),
        "video": args.video,
        "runtime": runtime,
    }
    print("\n".join(summary_lines(name, summary)), flush=True)  # shown even if a write fails
    if args.video:
        print(f"video: {args.video}")
    if args.output:
        write_json(args.output, record)
        print(f"wrote {args.output}")
    return 0


def _run_eval(args: argparse.Namespace) -> tuple[dict, dict, str]:
    """(eval JSON figures, runtime figures, what was evaluated) of either kind of `hactvq eval`."""
    from hactvq.experiment.evaluate import evaluate, evaluate_pretrained

    seed_overrides = [o for o in args.overrides if o.split("=")[0].strip() == "evaluate.seed"]
    if seed_overrides:
        raise ValueError(
            f"{seed_overrides[0]}: hactvq eval rolls out from --seed (default "
            "evaluate.tuning_seed, the tuning seeds); give --seed S"
        )
    chosen = [f"evaluate.episodes={args.episodes}"] if args.episodes is not None else []
    video = Path(args.video) if args.video else None
    if args.policy is not None:
        if args.episodes is None:
            raise ValueError("--policy needs --episodes N")
        ev, scene, ranges = _policy_settings(args, chosen)
        first = _first_seed(args, ev)
        summary, runtime = evaluate_pretrained(
            Path(args.policy), args.task, ev, scene, args.variant, video, first
        )
        return (
            summary | _seed_range(ranges, first, ev.episodes),
            runtime,
            f"{args.policy} on {args.task}",
        )
    missing = [
        f"--{k}"
        for k in ("dist", "model", "train-seed")
        if getattr(args, k.replace("-", "_")) is None
    ]
    if missing:
        raise ValueError(f"give --policy DIR, or {' '.join(missing)} of a pipeline model")
    # its videos would be thrown away: record only the one asked for, replay no failure
    p = load_params(
        args.params or "params.yaml",
        [
            *args.overrides,
            *chosen,
            f"tracking.n_videos={int(bool(video))}",
            "tracking.n_failure_videos=0",
        ],
    )
    paths = Paths(args.task, args.dist, args.model, args.variant or args.model, args.train_seed)
    first = _first_seed(args, p.evaluate)
    with tempfile.TemporaryDirectory() as videos:
        summary, runtime, written = evaluate(p, paths, Path(videos), first)
        if video is not None:  # the temporary folder may be on another disk: a copy
            video.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(written[0], video)
    # `evaluate`: the settings the variant ran under (evaluate() records them: a paper-rule
    # variant's selection rule is the paper's, not p.evaluate's)
    summary |= _seed_range(p.seed_ranges(), first, p.evaluate.episodes)
    return summary, runtime, paths.eval_cell


def _first_seed(args: argparse.Namespace, ev: EvaluateConfig) -> int:
    """--seed, else the tuning seeds: a tool run is where settings are tried and chosen."""
    return ev.tuning_seed if args.seed is None else int(args.seed)


def _seed_range(ranges: dict[str, range], first: int, episodes: int) -> dict[str, str]:
    """Which named seed range the rollouts are on."""
    seeds = range(first, first + episodes)
    hit = [name for name, r in ranges.items() if r.start < seeds.stop and seeds.start < r.stop]
    return {"seed_range": "+".join(hit) if hit else "unnamed"}


def _policy_settings(
    args: argparse.Namespace, chosen: list[str]
) -> tuple[EvaluateConfig, dict, dict[str, range]]:
    """(inference settings, scene, named seed ranges) of `hactvq eval --policy`: of
    `--params`, else of ./params.yaml, else the policy directory's own (its policy.json, which
    names the tuning and report seeds only): a downloaded model needs no checkout."""
    from hactvq.experiment.evaluate import pretrained_settings, sim_scene

    overrides = [*args.overrides, *chosen]
    if args.params is None and not Path("params.yaml").is_file():
        ev, scene = pretrained_settings(Path(args.policy), overrides)
        return (
            ev,
            scene,
            {
                "tuning": range(ev.tuning_seed, ev.tuning_seed + ev.episodes),
                "report": range(ev.seed, ev.seed + ev.episodes),
            },
        )
    p = load_params(args.params or "params.yaml", overrides)
    return p.evaluate, sim_scene(p), p.seed_ranges()


def summary_lines(name: str, s: dict) -> list[str]:
    """The eval JSON's headline figures (reporting/metrics.py summarize), as three lines."""
    n, fps = s["episodes"], s["fps"]

    def rate(key: str) -> str:
        low, high = s[f"{key}_ci95"]
        return f"{s[f'{key}_rate']:.0%} [{low:.0%}, {high:.0%}] ({s[f'{key}es']}/{n})"

    cost = s["time_cost_mean"]
    over = (
        "none (no success)"
        if cost is None
        else (
            f"{cost:.1f} steps ({cost / fps:.2f} s) mean, {s['time_cost_median']:.0f} median over "
            "successes"
        )
    )
    horizon = s["time_cost_horizon_mean"]
    where = f" ({s['seed_range']} seeds)" if "seed_range" in s else ""  # `hactvq eval`'s
    bad = s.get("nonfinite_action_seeds") or []
    return [
        f"{name}: {n} rollouts from seed {s['seeds'][0]}{where}, horizon {s['horizon']} steps",
        f"success {rate('success')} (95% Wilson); strict success {rate('strict_success')}",
        f"time cost {over}; {horizon:.1f} steps with failures at the horizon",
    ] + (
        [
            f"{len(bad)} rollouts ended, failed, on a NaN or infinite action (seeds "
            f"{', '.join(map(str, bad))})"
        ]
        if bad
        else []
    )


def _export(args: argparse.Namespace) -> int:
    """An episode store in another tool's layout (data/export.py)."""
    from hactvq.data.export import export
    from hactvq.data.store import EpisodeStore

    try:
        check_writable(args.out, directory=True)
        store = EpisodeStore.open(
            args.store, required=(), required_meta=(), load_images=not args.no_images
        )
        out = export(store, args.format, args.out, images=not args.no_images)
    except ValueError as e:  # StoreError included
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    print(f"wrote {out}: {args.format}, {store.n_episodes} episodes, {store.n_frames} frames")
    return 0


def _stability_table(args: argparse.Namespace) -> int:
    from hactvq.reporting.stability import stability_table

    try:
        print(stability_table(Path(args.root)))
    except (ValueError, KeyError, json.JSONDecodeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


def _study(args: argparse.Namespace) -> int:
    from hactvq.stage_time import study_time_left
    from hactvq.study import (
        Study,
        collect,
        compare,
        done_stages,
        progress,
        repo_root,
        rereport,
        run_elsewhere,
        run_study,
    )

    try:
        if args.action == "compare":
            print(compare([Path(d) for d in args.eval_dirs], args.dists))
            return 0
        if args.action == "run":
            if args.executor is not None:
                from hactvq.executors import check_kind

                check_kind(args.executor)
            return run_study(args.name, keep_going=args.keep_going, executor=args.executor)
        if args.action == "report":
            print(f"wrote {rereport(Study(args.name, repo_root()))}")
            return 0
        study = Study(args.name, repo_root())
        if not (study.workspace / "params.yaml").is_file():
            raise ValueError(
                f"study {args.name!r} has no workspace {study.workspace}: "
                f"run `hactvq study run {args.name}` first"
            )
        if args.action == "collect":
            collect(study)
        state = progress(study)
        left = None
        if state["missing"]:
            done, elsewhere = done_stages(study), run_elsewhere(study)
            left = study_time_left(study.workspace, study.results, done, elsewhere)
    except ValueError as e:  # ConfigError included
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    kept = state["committed"]
    more = f"; {len(kept)} more committed in {study.results}, not carried over yet" if kept else ""
    print(f"study {args.name}: {state['done']}/{state['total']} evaluations{more}")
    if left is not None:
        total, per_dataset = left
        print(f"  {total.line()}")
        for dataset, rest in per_dataset.items():
            if rest.stages:
                print(f"  next to finish: {dataset}, {rest.brief()}")
                break
    for cell in state["missing"]:
        print(f"  missing {cell}" + (" (committed)" if cell in kept else ""))
    return 0


def _bench(args: argparse.Namespace) -> int:
    from hactvq.bench import bench_params, run_bench, run_levers
    from hactvq.rollout_bench import print_rollout_bench, run_rollout_bench

    try:
        if args.rollouts:
            p, source = bench_params(args.params, args.preset)
            rows = run_rollout_bench(p, ["act", "hact_vq"], max_steps=args.max_steps)
            print_rollout_bench(rows, source)
        elif args.levers:
            rows = run_levers(
                args.params, quick=args.quick, preset=args.preset, with_compile=args.compile
            )
        else:
            rows = run_bench(args.params, quick=args.quick, preset=args.preset)
    except ConfigError as e:  # a bad params file or preset: one line, nothing timed
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(rows, indent=2))
    return 0


def _screen(args: argparse.Namespace) -> int:
    from hactvq.screening import screen_image, screen_recipes

    given = args.recipes if args.screen == "screen-recipes" else args.candidates
    try:
        rows = json.loads(given) if given else None
        if rows is not None and not (
            isinstance(rows, list) and all(isinstance(r, dict) for r in rows)
        ):
            raise ValueError("a list of objects")
    except ValueError as e:  # json.JSONDecodeError included
        print(f"error: {given!r} is not a JSON list of objects ({e})", file=sys.stderr)
        return 2
    try:
        if args.screen == "screen-recipes":
            screen_recipes(rows or [], args.out, args.params, args.store)
        else:
            screen_image(args.out, rows, args.store, args.steps)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hactvq", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="command", required=True)
    for add in (
        _add_config,
        _add_tools,
        _add_eval,
        _add_export,
        _add_study,
        _add_selection,
        _add_budget,
        _add_bench,
    ):
        add(sub)
    return p


def _add_config(sub: argparse._SubParsersAction) -> None:
    cfg = sub.add_parser("config", help="validate or compose params files")
    cfg_sub = cfg.add_subparsers(dest="action", required=True)
    check = cfg_sub.add_parser("check", help="validate a params file")
    check.add_argument("file", nargs="?", default="params.yaml")
    check.set_defaults(func=_config_check)
    comp = cfg_sub.add_parser("compose", help="compose a conf/ preset into a params file")
    comp.add_argument("profile", help="a preset of conf/: smoke, default, image, paper, ...")
    comp.add_argument("-o", "--output", help="write here instead of stdout")
    comp.add_argument("--conf-dir", default="conf")
    comp.add_argument(
        "--force",
        action="store_true",
        help="replace a git-tracked params file (the committed profile's)",
    )
    comp.set_defaults(func=_config_compose)


def _add_tools(sub: argparse._SubParsersAction) -> None:
    """The commands that hand their arguments on to a tool of their own."""
    ex = sub.add_parser(
        "experts",
        add_help=False,
        help="success table of the scripted experts (see `experts --help`)",
    )
    ex.set_defaults(func=_experts, passthrough=True)

    xs = sub.add_parser(
        "exp-show",
        add_help=False,
        help="DVC experiments side by side: changed params, then success and "
        "time cost per variant (dvc exp show's options pass through)",
    )
    xs.set_defaults(func=_exp_show, passthrough=True)

    sb = sub.add_parser(
        "sim-bench", add_help=False, help="demo generation steps/s against the raw MuJoCo loop"
    )
    sb.set_defaults(func=_sim_bench, passthrough=True)


def _add_eval(sub: argparse._SubParsersAction) -> None:
    ev = sub.add_parser(
        "eval",
        help="seeded rollouts of a trained policy: a pipeline model "
        "under other evaluate.* settings, or a policy directory on any task",
    )
    ev.add_argument("--policy", help="a policy directory (models/<run>, or one downloaded)")
    ev.add_argument("--task", required=True)
    for key in ("dist", "model"):
        ev.add_argument(f"--{key}", help="of a pipeline model (instead of --policy)")
    ev.add_argument("--train-seed", type=int, help="of a pipeline model (instead of --policy)")
    ev.add_argument(
        "--variant",
        help="default: the model; hact_vq_argmax for argmax codes, hact_vq_paper for the "
        "paper's selection rule",
    )
    ev.add_argument("--episodes", type=int, help="rollouts (default: evaluate.episodes)")
    ev.add_argument(
        "--seed",
        type=int,
        help="first rollout seed (default: evaluate.tuning_seed, the tuning seeds)",
    )
    ev.add_argument("--video", help="write the first rollout's video to this mp4")
    ev.add_argument(
        "--params",
        help="evaluate.* and sim.* settings (default ./params.yaml; "
        "with --policy and no ./params.yaml, the directory's policy.json)",
    )
    ev.add_argument("-o", "--output", help="write the eval JSON here")
    ev.add_argument("overrides", nargs="*", help="evaluate.* overrides, e.g. evaluate.n_samples=20")
    ev.set_defaults(func=_eval)


def _add_export(sub: argparse._SubParsersAction) -> None:
    xp = sub.add_parser(
        "export", help="an episode store as a LeRobot dataset or a diffusion_policy replay buffer"
    )
    xp.add_argument("--format", required=True, choices=("lerobot", "replay-buffer"))
    xp.add_argument("--store", required=True, help="e.g. data/demos/transfer_cube-uniform.zarr")
    xp.add_argument("--out", required=True, help="a new directory")
    xp.add_argument("--no-images", action="store_true", help="leave the camera images out")
    xp.set_defaults(func=_export)

    st = sub.add_parser(
        "stability-table", help="markdown table of a study: <recipe>/<setting>-<dist>-s<seed>.json"
    )
    st.add_argument("root")
    st.set_defaults(func=_stability_table)


def _add_selection(sub: argparse._SubParsersAction) -> None:
    sl = sub.add_parser(
        "selection",
        help="the selection rules of TO on the same models, on the tuning seeds (issue 29)",
    )
    sl_sub = sl.add_subparsers(dest="action", required=True)
    run = sl_sub.add_parser("run", help="train conf/selection.yaml's models, evaluate each rule")
    run.add_argument("--settings", nargs="+", help="of hactvq.selection_sweep.SETTINGS (all)")
    run.add_argument("--dists", nargs="+", help="of the preset's experiment.dists (all)")
    run.add_argument("--jobs", type=int, default=1, help="evaluations at once (1)")
    run.add_argument(
        "--no-train", action="store_true", help="evaluate the worktree's models as they are"
    )
    run.add_argument(
        "--preset",
        default="selection",
        help="whose study's models: selection (trains its own), or another study's worktree "
        "(.studies/NAME), evaluation only, e.g. image",
    )
    run.add_argument(
        "--seeds",
        choices=("tuning", "report"),
        default="tuning",
        help="tuning (choose a rule there) or report (the chosen rule; name it in --settings)",
    )
    run.set_defaults(func=_selection_run)
    tab = sl_sub.add_parser("table", help="write studies/selection/README.md from its files")
    tab.set_defaults(func=_selection_table)
    ch = sl_sub.add_parser("chosen", help="print the rule chosen on the tuning seeds")
    ch.add_argument("--preset", default="selection", help="whose study's models (selection)")
    ch.set_defaults(func=_selection_chosen)


def _selection_run(args: argparse.Namespace) -> int:
    from hactvq.selection_sweep import run_sweep

    try:
        failed = run_sweep(
            args.settings,
            args.dists,
            args.jobs,
            train_first=not args.no_train,
            seeds=args.seeds,
            preset=args.preset,
        )
    except ValueError as e:
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    return 1 if failed else 0


def _selection_chosen(args: argparse.Namespace) -> int:
    from hactvq.selection_sweep import chosen

    try:
        rule = chosen(preset=args.preset)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    if rule is None:
        print("error: no rule was evaluated on every dataset of the tuning seeds", file=sys.stderr)
        return 2
    print(rule)
    return 0


def _wrote(write: Callable[[], Path]) -> int:
    """Print the page `write` wrote; a ValueError is one line and exit 2."""
    try:
        print(f"wrote {write()}")
    except ValueError as e:
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    return 0


def _selection_table(args: argparse.Namespace) -> int:
    from hactvq.selection_sweep import sweep_table

    return _wrote(sweep_table)


def _add_budget(sub: argparse._SubParsersAction) -> None:
    bd = sub.add_parser(
        "budget", help="a study's training budget per task, screened on ACT/const (issue 30)"
    )
    bd_sub = bd.add_subparsers(dest="action", required=True)
    run = bd_sub.add_parser("run", help="train ACT/const at each budget, roll out on tuning seeds")
    run.add_argument("--steps", type=int, nargs="+", required=True, help="candidate budgets")
    run.add_argument("--tasks", nargs="+", help="of the preset's experiment.tasks (all)")
    run.set_defaults(func=_budget_run)
    tab = bd_sub.add_parser("table", help="write studies/NAME_budget/README.md from its files")
    tab.set_defaults(func=_budget_table)
    ch = bd_sub.add_parser("chosen", help="print the chosen train_gcact.task_steps")
    ch.set_defaults(func=_budget_chosen)
    for parser in (run, tab, ch):
        parser.add_argument(
            "--preset", default="image_table", help="the study screened (conf/NAME_budget.yaml)"
        )


def _budget_run(args: argparse.Namespace) -> int:
    from hactvq.budget_screen import run_screen

    try:
        return run_screen(args.steps, args.tasks, preset=args.preset)
    except ValueError as e:  # ConfigError included
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2


def _budget_table(args: argparse.Namespace) -> int:
    from hactvq.budget_screen import screen_table

    return _wrote(lambda: screen_table(preset=args.preset))


def _budget_chosen(args: argparse.Namespace) -> int:
    from hactvq.budget_screen import Screen
    from hactvq.reporting.budget import chosen, steps_line
    from hactvq.study import repo_root

    picks = chosen(Screen(repo_root(), args.preset).out)
    if not picks:
        print(
            f"error: no budget of {args.preset} screened yet (hactvq budget run)", file=sys.stderr
        )
        return 2
    print(steps_line(picks))
    return 0


def _add_study(sub: argparse._SubParsersAction) -> None:
    sd = sub.add_parser("study", help="run, collect or inspect a study (conf/NAME.yaml)")
    sd_sub = sd.add_subparsers(dest="action", required=True)
    for action, text in (
        ("run", "prepare the worktree, dvc repro, collect"),
        ("collect", "copy the results so far into studies/NAME/"),
        ("status", "evaluations done / total, and the stage time left"),
        ("report", "rebuild studies/NAME/'s report from its files"),
    ):
        a = sd_sub.add_parser(action, help=text)
        a.add_argument("name", help="the preset conf/NAME.yaml")
        if action == "run":
            a.add_argument(
                "--keep-going",
                action="store_true",
                help="dvc repro --keep-going: run what does not depend on a failure",
            )
            a.add_argument(
                "--executor",
                metavar="local|submitit",
                help="where each dataset runs: here (local), or a submitit job each (Slurm, or "
                "its local executor), through executor.dvc_remote and executor.tracking_uri; "
                "default: the params' executor.kind",
            )
        a.set_defaults(func=_study)
    cmp_ = sd_sub.add_parser("compare", help="seed means of several folders of eval JSON")
    cmp_.add_argument("eval_dirs", nargs="+", help="e.g. reports/eval studies/NAME/reports/eval")
    cmp_.add_argument("--dists", nargs="*", help="only these speed distributions")
    cmp_.set_defaults(func=_study)


def _add_bench(sub: argparse._SubParsersAction) -> None:
    b = sub.add_parser("bench", help="training samples/s, memory and inference latency")
    b.add_argument("--json", action="store_true")
    b.add_argument(
        "--params",
        default="params.yaml",
        help="the settings to time, e.g. a study's .studies/NAME/params.yaml",
    )
    b.add_argument("--preset", help="time a conf/ preset instead, e.g. image (conf/image.yaml)")
    b.add_argument("--quick", action="store_true", help="fewer timed steps (for tests)")
    b.add_argument(
        "--rollouts",
        action="store_true",
        help="time an evaluation's rollouts instead: one at a time, then batched",
    )
    b.add_argument(
        "--max-steps",
        type=int,
        default=290,
        help="with --rollouts: steps of every episode (a trained one's mean)",
    )
    b.add_argument(
        "--levers",
        action="store_true",
        help="issue 25's speed levers on a training step (bf16, channels_last, "
        "threads, augment), each alone and together",
    )
    b.add_argument(
        "--compile",
        action="store_true",
        help="with --levers: torch.compile too (minutes of compiling per model)",
    )
    b.set_defaults(func=_bench)
    _add_screens(b)


def _add_screens(b: argparse.ArgumentParser) -> None:
    screens = b.add_subparsers(
        dest="screen",
        metavar="{screen-recipes,screen-image}",
        help="the screens of reports/throughput/ (hactvq.screening)",
    )
    sr = screens.add_parser(
        "screen-recipes",
        help="training recipes on a labeled store: "
        "wall time and whole-validation-split loss, a JSON line each",
    )
    sr.add_argument(
        "recipes",
        help='a JSON list, e.g. \'[{"model": "act", "bs": 32, '
        '"lr": 1e-3, "sched": "cosine", "steps": 1800}]\'',
    )
    sr.add_argument("out", help="JSONL file the rows are appended to")
    sr.add_argument(
        "--params", default=argparse.SUPPRESS, help="the other settings (default params.yaml)"
    )
    sr.add_argument("--store", default="data/labeled/transfer_cube-uniform.zarr")
    sr.set_defaults(func=_screen)
    si = screens.add_parser(
        "screen-image",
        help="conf/image.yaml with changes, each timed in `hactvq bench`'s cells, a JSON line each",
    )
    si.add_argument("out", help="JSONL file the rows are appended to")
    si.add_argument(
        "candidates",
        nargs="?",
        help="a JSON list of candidates (default: the preset, then one change each)",
    )
    si.add_argument("--store", help="a labeled image store: a short training per candidate")
    si.add_argument("--steps", type=int, default=600, help="its training steps")
    si.set_defaults(func=_screen)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)
    if getattr(args, "passthrough", False):
        args.rest = rest  # the tool parses its own flags
    elif rest:
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    try:
        return int(args.func(args))
    except OSError as e:  # a disk full or a folder gone mid-write: one line, not a traceback
        print(f"error: {os_error_line(e)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
