"""The ``compenv`` command: list and show tasks, check splits, evaluate, report, reference agents, leaderboards,
render, run experiments, record and load datasets, demo.

Over 400 lines, for a reason: one thin handler and one parser entry per subcommand, each handing its
work to the module that does it; split into one module per subcommand, a reader would jump files
to see what a flag becomes.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence

import yaml

from compenv._checks import comma_list
from compenv.io import OutputError, check_output
from compenv.tasks.catalog import PHASES
from compenv.tasks.filters import tasks
from compenv.tasks.splits import SplitError, available_splits, load_split


def _cmd_list(args: argparse.Namespace) -> int:
    chosen = tasks(verb=args.verb, object=args.object, split=args.split, phase=args.phase, family=args.family)
    split = load_split(args.split) if args.split else None
    print(f"{'task':28s} {'tokens':34s} {'kind' if split else 'env id'}")
    for t in chosen:
        last = split.kind(t.name) if split else t.env_id
        tokens = ", ".join(f"{c}={tok}" for c, tok in t.tokens.items())
        print(f"{t.name:28s} {tokens:34s} {last}")
    print(f"{len(chosen)} tasks")
    return 0


def _cmd_check_split(args: argparse.Namespace) -> int:
    status = 0
    for path in args.files:
        try:
            split = load_split(path)
        except (SplitError, FileNotFoundError, ValueError) as err:
            print(err, file=sys.stderr)
            status = 1
            continue
        kinds = [split.kinds[t] for t in split.test]
        print(
            f"{path}: ok: split {split.name!r} ({split.family}), {len(split.train)} train, "
            f"{kinds.count('recombination')} recombination, {kinds.count('novel')} novel; digest {split.digest}"
        )
    return status


#: What each folder-writing command writes (compenv.io.check_output): the file it writes first, then
#: the names of everything it writes; any other entry of an --out folder is refused without --force.
REPORT_FILES = ("report.json", ("report.json", "report.md", "report.html", "*.png", "comparison.md", "comparison.json"))
EXPERIMENT_FILES = (
    "experiment.yaml",
    ("experiment.yaml", "plan.json", "jobs", "outputs.json", "reports", "comparisons", "figures", "results.*",
     "README.md"),
)  # fmt: skip
DEMO_FILES = ("expert", ("expert", "random", "wm3c", "references", "*_tasks.png"))


def _cmd_render(args: argparse.Namespace) -> int:
    if bool(args.grid) == bool(args.task):
        print("give either TASK --video OUT.mp4, or --grid OUT.png", file=sys.stderr)
        return 2
    if args.grid or args.video:
        option = "--grid" if args.grid else "--video"
        check_output(args.grid or args.video, folder=False, force=args.force, option=option)
    if args.grid:
        from compenv.gallery import render_grid

        if args.split:
            split = load_split(args.split)
            names, kinds = [t.name for t in split.tasks()], dict(split.kinds)
        else:
            names, kinds = [t.name for t in tasks(family="metaworld")], None
        out = render_grid(
            names,
            args.grid,
            size=args.size,
            columns=args.columns,
            seed=args.seed,
            kinds=kinds,
            render_quality=args.quality,
        )
        print(f"wrote {out}")
        return 0
    if not args.video:
        print("give --video OUT.mp4 (or .gif) with TASK", file=sys.stderr)
        return 2
    from compenv.gallery import record_video

    out, result = record_video(
        args.task, args.video, agent=args.agent, seed=args.seed, size=args.size, render_quality=args.quality
    )
    print(f"wrote {out}: {result['length']} steps, success {result['success']}, return {result['return']:.1f}")
    return 0


def positive_float(text: str) -> float:
    """An argparse type: a finite float > 0 (argparse names the option and the value when it is not)."""
    value = float(text)
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {text!r}")
    return value


def parse_env_kwargs(pairs: Sequence[str]) -> dict:
    """``--env KEY=VALUE`` pairs as environment settings (values parsed as YAML: 64, true, state)."""
    out = {}
    for pair in pairs or ():
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"--env expects KEY=VALUE, got {pair!r}")
        out[key] = yaml.safe_load(value)
    return out


def _cmd_eval(args: argparse.Namespace) -> int:
    from compenv.eval.evaluation import EvaluationInterrupted, evaluate

    if args.resume and not args.out:
        print("--resume continues the evaluation recorded beside --out FILE.json: give --out", file=sys.stderr)
        return 2
    record = record_path(args.out) if args.out else None
    if args.out:  # before any episode runs: a bad path would lose them all
        if not (args.force or args.resume) and os.path.exists(record):
            which = "exists, with the record of its episodes" if os.path.exists(args.out) else "has the record"
            raise OutputError(
                f"--out {args.out!r} {which} of an earlier evaluation beside it ({record}): pass --resume to "
                "continue that evaluation, --force to replace both, or choose another path"
            )
        check_output(args.out, folder=False, force=args.force or args.resume)
    if args.video < 0:
        print(f"--video is a number of episodes per task (>= 0), got {args.video}", file=sys.stderr)
        return 2
    videos = None
    if args.video:
        if not args.out:
            print("--video writes the videos beside the report: give --out FILE.json", file=sys.stderr)
            return 2
        videos = video_folder(args.out)
        check_output(videos, folder=True, force=args.force or args.resume, option="--video")
    try:
        report = evaluate(
            **_evaluate_kwargs(args),
            record=record,
            resume=args.resume,
            replace_record=args.force and not args.resume,
            video=args.video,
            video_dir=videos,
        )
    except EvaluationInterrupted as stop:
        print(stop.summary(), file=sys.stderr)
        return 143 if stop.signal_name == "SIGTERM" else 130
    print(report.table())
    if args.out:
        report.stamp["source"] = args.out
        here = os.path.dirname(os.path.abspath(args.out))
        report.videos = {t: [os.path.relpath(p, here) for p in paths] for t, paths in report.videos.items()}
        print(f"\nwrote {report.to_json(args.out)} (episodes recorded in {record})")
        if report.videos:
            print(f"wrote {sum(map(len, report.videos.values()))} videos in {videos}")
    return 0


def record_path(out: str) -> str:
    """The record file of ``compenv eval --out FILE.json``: ``FILE.episodes.jsonl`` beside it."""
    from pathlib import Path

    path = Path(out)
    return str(path.with_name(path.stem + ".episodes.jsonl"))


def _evaluate_kwargs(args: argparse.Namespace) -> dict:
    """``compenv eval``'s arguments as :func:`compenv.evaluate`'s."""
    return dict(
        agent=args.agent,
        split=args.split,
        phase=args.phase,
        tasks=comma_list(args.tasks),
        episodes=args.episodes,
        seed=args.seed,
        vectorization_mode=args.mode,
        num_envs=args.num_envs,
        run=args.run,
        stepping=args.stepping,
        agent_args=parse_agent_args(args.agent_arg),
        name=args.name,
        **parse_env_kwargs(args.env),
    )


REFERENCE_FILES = ("references.json", ("references.json", "references.md", "*-train.json", "*-test.json"))


def _cmd_references(args: argparse.Namespace) -> int:
    from pathlib import Path

    from compenv.eval.references import evaluate_references, write_references

    marker, own = REFERENCE_FILES
    check_output(args.out, marker=marker, own=own, force=args.force)
    tasks = comma_list(args.tasks)
    references = evaluate_references(args.split, args.episodes, args.seed, tasks=tasks, **parse_env_kwargs(args.env))
    written = write_references(references, args.out)
    print(Path(written[-1]).read_text())
    print(f"wrote {len(written)} files to {args.out}")
    return 0


def parse_agent_args(pairs: Sequence[str]) -> dict:
    """``--agent-arg KEY=VALUE`` pairs as keyword arguments of the agent's class or factory (YAML scalars)."""
    out = {}
    for pair in pairs or ():
        key, sep, value = pair.partition("=")
        key = key.strip()
        if not sep or not key.isidentifier():
            raise ValueError(f"--agent-arg expects KEY=VALUE with KEY a Python name, got {pair!r}")
        if key in out:
            raise ValueError(f"--agent-arg {key} is given twice")
        out[key] = yaml.safe_load(value) if value.strip() else ""
    return out


def video_folder(out: str) -> str:
    """Where ``compenv eval --out FILE.json --video N`` writes the videos: ``FILE.videos/`` beside it."""
    from pathlib import Path

    path = Path(out)
    return str(path.with_name(path.stem + ".videos"))


def _cmd_report(args: argparse.Namespace) -> int:
    from compenv.eval.compat import agent_label
    from compenv.eval.plots import write_report
    from compenv.eval.report import Report

    marker, own = REPORT_FILES
    check_output(args.out, marker=marker, own=own, force=args.force)
    if (args.adaptation or args.learning) and not args.html:
        print("--adaptation and --learning draw curves in the HTML report: add --html", file=sys.stderr)
        return 2
    extras = _html_extras(args) if args.html else {}  # read before anything is written

    def read(paths: Sequence[str]) -> Report:
        reports = []
        for path in paths:
            r = Report.from_json(path)
            r.stamp["source"] = path
            reports.append(r)
        return Report.merge(reports)

    # the files of one agent merge into its report; those of a second agent are compared with it
    by_agent: dict[str, list[str]] = {}
    for path in args.files:
        by_agent.setdefault(agent_label(Report.from_json(path)), []).append(path)
    if len(by_agent) > 2:
        print(
            f"report files of {len(by_agent)} agents ({', '.join(by_agent)}): give one agent's, or two", file=sys.stderr
        )
        return 2
    groups = list(by_agent.values())
    if bool(args.random) != bool(args.planner):
        print(
            "give both --random and --planner (the two references of the normalized score), or neither", file=sys.stderr
        )
        return 2
    merged = read(groups[0])
    other = read(groups[1]) if len(groups) == 2 else None
    if args.random:
        random, planner = read(args.random), read(args.planner)
        merged = merged.normalized(random, planner)
        other = other.normalized(random, planner) if other is not None else None
    files = write_report(merged, args.out)
    if args.html:
        from pathlib import Path

        from compenv.eval.report_html import write_report_html

        source_dir = Path(groups[0][0]).parent  # the report's video paths are relative to its file's folder
        files["html"] = write_report_html(merged, Path(args.out) / "report.html", source_dir=source_dir, **extras)
    print(merged.table())
    if other is not None:
        from pathlib import Path

        from compenv.eval.compare import compare, comparison_markdown, profile_plot
        from compenv.io import atomic_write_text

        result = compare(merged, other)
        out = Path(args.out)
        files["comparison"] = atomic_write_text(out / "comparison.md", comparison_markdown(result))
        files["comparison_json"] = atomic_write_text(out / "comparison.json", json.dumps(result, indent=1))
        files["profiles"] = profile_plot(result, out / "profiles.png")
        lo, hi = result["probability_of_improvement_ci"]
        print(
            f"\nX = {result['labels'][0]}, Y = {result['labels'][1]} ({result['units']}): "
            f"P(X > Y) = {result['probability_of_improvement']:.3f} [{lo:.3f}, {hi:.3f}]"
        )
    print("\n" + halfwidth_lines(merged, args.target_halfwidth))
    print("\nwrote " + ", ".join(str(p) for p in files.values()))
    return 0


def _html_extras(args: argparse.Namespace) -> dict:
    """``compenv report --html``'s curves: ``--adaptation`` (an adaptation report) and ``--learning`` runs."""
    from compenv.eval.adaptation import AdaptationReport
    from compenv.eval.report_html import learning_curve_points

    learning = {}
    for spec in args.learning or ():
        name, sep, run = spec.partition("=")
        if not sep or os.path.exists(spec):
            name, run = os.path.basename(os.path.normpath(spec)), spec
        learning[name] = learning_curve_points(run)
    adaptation = AdaptationReport.from_json(args.adaptation) if args.adaptation else None
    return {"learning": learning or None, "adaptation": adaptation}


def _cmd_leaderboard(args: argparse.Namespace) -> int:
    from compenv.eval.leaderboard import board_markdown, read_reports, write_leaderboards

    boards, written = write_leaderboards(read_reports(args.files), args.out, force=args.force)
    for board in boards if args.print else ():
        print(board_markdown(board))
    for split, files in written.items():
        print(f"split {split}: wrote " + ", ".join(str(p) for p in files.values()))
    return 0


def halfwidth_lines(report, target: float | None) -> str:
    """Each group's CI half-width and the widest task's; with ``target``, how many episodes or runs would reach it."""
    rows = report.halfwidths(target)
    tasks = {k: v for k, v in rows.items() if not k.startswith("group:")}
    widest = max(tasks, key=lambda t: tasks[t]["halfwidth"] if math.isfinite(tasks[t]["halfwidth"]) else -1.0)
    lines = ["CI half-widths" + (f" (target {target:g})" if target is not None else "") + ":"]
    for name in [*(k for k in rows if k.startswith("group:")), widest]:
        row = rows[name]
        label = name.removeprefix("group:") if name.startswith("group:") else f"{name} (widest task)"
        text = f"  {label:32s} {row['halfwidth']:.3f}  ({row['runs']} run(s) x {row['episodes_per_run']} episodes)"
        if "needed" in row:
            ((unit, count),) = row["needed"].items()
            have = row["runs"] if unit == "runs" else row["episodes_per_run"]
            unit_text = "runs" if unit == "runs" else "episodes per task and run"
            text += " target met" if count <= have else f"  -> about {count} {unit_text}"
        lines.append(text)
    if target is not None:
        lines.append("  " + target_verdict(tasks, target))
    return "\n".join(lines)


def target_verdict(tasks: dict, target: float) -> str:
    """Whether every task's CI half-width is at most ``target``: met only if each task's is (one not computed fails)."""
    missed = [t for t, row in tasks.items() if not (math.isfinite(row["halfwidth"]) and row["halfwidth"] <= target)]
    if not missed:
        return f"target {target:g} met by every task ({len(tasks)})"
    uncomputed = [t for t in missed if not math.isfinite(tasks[t]["halfwidth"])]
    text = f"target {target:g} NOT met: {len(missed)} of {len(tasks)} tasks wider"
    if uncomputed:
        text += f" ({len(uncomputed)} with no CI: one episode)"
    return text + ": " + ", ".join(missed[:8]) + (", ..." if len(missed) > 8 else "")


def _cmd_show(args: argparse.Namespace) -> int:
    from compenv.gallery import render_grid
    from compenv.tasks.catalog import get_task
    from compenv.tasks.splits import available_splits as splits

    spec = get_task(args.task)
    print(f"{spec.name}  ({spec.env_id}, Meta-World {spec.metaworld_name})")
    ids = zip(spec.tokens.items(), spec.token_ids, strict=True)
    print("  tokens: " + ", ".join(f"{c}={t} (id {i})" for (c, t), i in ids))
    print(f"  {spec.description}")
    for name in splits():
        split = load_split(name)
        if split.family == spec.family:
            kind = split.kind(spec.name)
            print(f"  split {name}: {kind if kind else 'not in this split'}")
    frame = args.frame or f"results/cards/{spec.name}.png"
    check_output(frame, folder=False, force=args.force or not args.frame, option="--frame")  # its own card: replaced
    render_grid([spec.name], frame, size=args.size, columns=1, progress=False)
    print(f"  frame: {frame}")
    return 0


def _cmd_experiment(args: argparse.Namespace) -> int:
    from compenv.experiment.spec import load_experiment

    exp = load_experiment(args.config)
    if not args.dry_run:  # a rerun resumes in the folder it wrote; any other folder must be new or empty
        marker, own = EXPERIMENT_FILES
        check_output(args.out, marker=marker, own=own, force=args.force)
    if args.dry_run:
        from compenv.experiment.jobs import plan

        for warning in exp.warnings:
            print(f"warning: {warning}")
        jobs = plan(exp, args.out)
        for job in jobs:
            state = "done" if job.done() else "to run"
            print(f"{job.kind:5s} {job.name:48s} {job.cpus:g} CPU {job.gpus:g} GPU  {state}")
        print(f"{len(jobs)} jobs ({sum(not j.done() for j in jobs)} to run); the file is valid")
        return 0
    if args.outputs_only:
        from compenv.experiment.jobs import plan
        from compenv.experiment.outputs import write_outputs

        jobs = plan(exp, args.out)
        missing = [j.name for j in jobs if not j.done()]
        if missing:
            raise ValueError(f"{len(missing)} jobs are not done (run without --outputs-only): {', '.join(missing[:5])}")
        write_outputs(exp, jobs, args.out, force=True)
        return 0
    from compenv.experiment.runner import run_experiment

    try:
        result = run_experiment(exp, args.out, address=args.address, num_cpus=args.cpus, num_gpus=args.gpus)
    except KeyboardInterrupt:
        return 130
    return 1 if result["failed"] else 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from compenv.demo import main as demo_main

    marker, own = DEMO_FILES
    check_output(args.out, marker=marker, own=own, force=args.force)
    return demo_main(out_dir=args.out, episodes=args.episodes)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="compenv", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("list", help="list tasks with their tokens (and kind, with --split)")
    p.add_argument("--split", help=f"a split name ({', '.join(available_splits())}) or YAML file")
    p.add_argument("--phase", choices=PHASES, help="only the train or test tasks of --split")
    p.add_argument("--verb", help="only tasks with this verb token")
    p.add_argument("--object", help="only tasks with this object token")
    p.add_argument("--family", help="only tasks of this family (e.g. metaworld)")
    p.set_defaults(func=_cmd_list)

    p = sub.add_parser("check-split", help="validate split YAML files (exit 1 if any is invalid)")
    p.add_argument("files", nargs="+", help="split YAML files or names of shipped splits")
    p.set_defaults(func=_cmd_check_split)

    p = sub.add_parser("show", help="one task's card: tokens, description, splits, a rendered frame")
    p.add_argument("task")
    p.add_argument("--frame", metavar="OUT.png", help="where to write the frame (default results/cards/TASK.png)")
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--force", action="store_true", help="replace an existing --frame file")
    p.set_defaults(func=_cmd_show)

    p = sub.add_parser("eval", help="evaluate an agent on a split and print the per-task table")
    p.add_argument(
        "--agent",
        required=True,
        help="random, expert (CompMW), planner, planner:H or constant:K (CompSynth), PLUGIN:ARG (an installed "
        "agent plugin, e.g. mtsac:runs/NAME), sb3:ALGO:MODEL.zip (a saved Stable-Baselines3 PPO, SAC, TD3, A2C or "
        "DQN model), "
        "path/to/file.py:NAME or MODULE:NAME (from the current folder): a class, a function returning an agent, "
        "a function agent fn(obs[, info]) or an agent instance (docs/agents-byo.md)",
    )
    p.add_argument(
        "--agent-arg",
        action="append",
        metavar="KEY=VALUE",
        help="keyword argument of the --agent class or factory (repeatable; values read as YAML: 64, true, a text)",
    )
    p.add_argument(
        "--name",
        help="the agent's name in the report (default: its describe(), name or class); reports of different "
        "names never merge",
    )
    p.add_argument(
        "--video",
        type=int,
        default=0,
        metavar="N",
        help="record the first N episodes of each task as mp4 from the envs' camera, in FILE.videos/ beside --out "
        "(CompMW, any obs_mode)",
    )
    p.add_argument("--split", default="wm3c", help="split name or YAML file (default wm3c)")
    p.add_argument("--phase", default="test", choices=("train", "test", "all"))
    p.add_argument(
        "--tasks",
        metavar="A,B",
        help="only these tasks of the phase, comma-separated (e.g. the tasks a run was trained on)",
    )
    p.add_argument("--episodes", type=int, default=10, help="episodes per task (default 10)")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed: fixes the episodes (default 0)")
    p.add_argument("--run", help="id of the training run the agent comes from (runs on the same episodes merge)")
    p.add_argument(
        "--mode", default="sync", choices=("sync", "async"), help="sync: in this process; async: in worker processes"
    )
    p.add_argument(
        "--stepping",
        default="auto",
        choices=("auto", "lockstep", "episodes"),
        help="lockstep: all tasks' envs step together; episodes (async): each worker runs whole tasks on its own copy "
        "of the agent, same records; auto (default): episodes for an async agent with clone() that does not act "
        "batched, else lockstep",
    )
    p.add_argument(
        "--num-envs",
        type=int,
        help="tasks run side by side (default: all of the phase); with episodes stepping, the worker processes "
        "(default: one per CPU)",
    )
    p.add_argument("--env", action="append", metavar="KEY=VALUE", help="environment setting, e.g. obs_mode=state")
    p.add_argument(
        "--out",
        metavar="FILE.json",
        help="write the report here (atomically); each finished episode is recorded as it ends in "
        "FILE.episodes.jsonl beside it, so that Ctrl-C or SIGTERM keeps them",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the evaluation recorded beside --out: run only the episodes its record file lacks",
    )
    p.add_argument("--force", action="store_true", help="replace an existing --out file")
    p.set_defaults(func=_cmd_eval)

    p = sub.add_parser(
        "references",
        help="the split's reference agents on the protocol's episodes (CompSynth: random, each constant action, "
        "the best single and per-task constant action, the planner; CompMW: random, expert)",
    )
    p.add_argument("--split", default="synthetic", help="split name or YAML path (default synthetic)")
    p.add_argument("--episodes", type=int, default=5, help="episodes per task (default 5)")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed: the episodes (default 0)")
    p.add_argument("--tasks", help="comma-separated subset of the split's tasks (default: all)")
    p.add_argument("--env", action="append", metavar="KEY=VALUE", help="environment setting, e.g. process_seed=5")
    p.add_argument("--out", required=True, metavar="DIR", help="folder of the reports and references.{json,md}")
    p.add_argument("--force", action="store_true", help="write into an --out folder that holds other files")
    p.set_defaults(func=_cmd_references)

    p = sub.add_parser(
        "report", help="merge report JSON files into markdown and plots; with a second agent's, compare the two"
    )
    p.add_argument(
        "files",
        nargs="+",
        help="report JSON files (seeds, runs and phases of one agent and split; files of a second agent are "
        "compared with the first: probability of improvement, paired differences, performance profiles)",
    )
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--force", action="store_true", help="write into an --out folder that holds other files")
    p.add_argument(
        "--random",
        nargs="+",
        metavar="R.json",
        help="with --planner: report the normalized score, (return - random's) / (planner's - random's), "
        "with these reports of the random agent as its 0",
    )
    p.add_argument(
        "--planner",
        nargs="+",
        metavar="P.json",
        help="with --random: reports of the planner agent (on CompSynth; any upper reference) as its 1",
    )
    p.add_argument(
        "--target-halfwidth",
        type=positive_float,
        metavar="H",
        help="print how many episodes per task (one run) or runs would bring each CI's half-width to H",
    )
    p.add_argument(
        "--html",
        action="store_true",
        help="also write report.html: one self-contained page (heatmap, bars with intervals, curves, stamp, videos)",
    )
    p.add_argument("--adaptation", metavar="A.json", help="with --html: draw this adaptation report's curves")
    p.add_argument(
        "--learning",
        action="append",
        metavar="[NAME=]RUN",
        help="with --html: draw the learning curve of a training run (its evals/stepN-{train,test}.json); repeatable",
    )
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser(
        "leaderboard",
        help="a table per split of every agent in the report files: IQM, mean and gap per kind, per-task cells",
    )
    p.add_argument(
        "files",
        nargs="+",
        help="report JSON files (compenv eval --out); one agent's files (same name and fingerprint) merge into its row",
    )
    p.add_argument(
        "--out", required=True, metavar="DIR", help="writes DIR/SPLIT/leaderboard.md, .html and .json for each split"
    )
    p.add_argument("--force", action="store_true", help="write into a split folder that holds other files")
    p.add_argument("--print", action="store_true", help="also print each board's markdown")
    p.set_defaults(func=_cmd_leaderboard)

    p = sub.add_parser("render", help="a video of one episode of TASK, or a labelled grid of tasks")
    p.add_argument("task", nargs="?", help="task to record (with --video)")
    p.add_argument("--video", metavar="OUT.mp4", help="write a video (.mp4 or .gif) of one episode")
    p.add_argument("--agent", default="expert", help="agent for --video (default expert)")
    p.add_argument("--grid", metavar="OUT.png", help="write a grid of first frames to this PNG")
    p.add_argument("--split", help="grid: only this split's tasks, labelled with their kind")
    p.add_argument("--size", type=int, default=None, help="frame size in pixels (grid 128, video 256)")
    p.add_argument("--columns", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quality", choices=("fast", "standard"), default="fast")
    p.add_argument("--force", action="store_true", help="replace an existing --video or --grid file")
    p.set_defaults(func=_cmd_render)

    p = sub.add_parser(
        "experiment", help="agents x seeds x test tasks on Ray: train, adapt, then merged reports, figures, tables"
    )
    p.add_argument("config", help="experiment YAML file, or the name of a shipped one (paper, cpu, ablation5, smoke)")
    p.add_argument(
        "--out", required=True, metavar="DIR", help="results folder (jobs keyed by config digest: a rerun resumes)"
    )
    p.add_argument("--address", help="join this Ray cluster (e.g. auto, or ray://HOST:10001) instead of a local Ray")
    p.add_argument("--cpus", type=float, help="CPUs of the local Ray (default: all of this machine)")
    p.add_argument("--gpus", type=float, help="GPUs of the local Ray (default: Ray's detection)")
    p.add_argument("--dry-run", action="store_true", help="validate the file and list the jobs; run nothing")
    p.add_argument("--outputs-only", action="store_true", help="rewrite the outputs of a finished experiment")
    p.add_argument("--force", action="store_true", help="write into an --out folder holding other files")
    p.set_defaults(func=_cmd_experiment)

    from compenv.datasets.cli import add_parser as add_dataset_parser

    add_dataset_parser(sub, parse_env_kwargs)

    p = sub.add_parser("demo", help="the README's main job: expert and random agents evaluated on wm3c, with reports")
    p.add_argument("--out", default="results/demo", help="output folder (default results/demo)")
    p.add_argument("--force", action="store_true", help="write into an --out folder that holds other files")
    p.add_argument("--episodes", type=int, default=2, help="episodes per task and agent (default 2)")
    p.set_defaults(func=_cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``compenv`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, RuntimeError) as err:
        parser.exit(2, f"compenv {args.command}: error: {err}\n")


if __name__ == "__main__":
    sys.exit(main())
