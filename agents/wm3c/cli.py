"""``wm3c``: the WM3C world model's command line.

wm3c identify --preset synthetic --out DIR [--seed S] [--set key=value ...] [--resume]
wm3c train --split wm3c --preset tiny --steps N --out DIR [--env obs_mode=state] [--resume]
wm3c pretrain --split wm3c --preset tiny --out DIR [--dataset DATASET_DIR] [--resume]
wm3c adapt --checkpoint RUN --task TASK --steps N --out DIR [--budgets ...] [--full]
wm3c adapt-all --checkpoint RUN --budgets 0 1000 5000 --out DIR [--full]
wm3c plot RUN [RUN ...] --out curves.png [--references DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from agents.common import ConfigError, RunDirError
from agents.common.checkpoint import CheckpointError
from agents.common.run import ADAPT_FILES
from compenv.io import check_output


def _common(p: argparse.ArgumentParser, preset: str) -> None:
    p.add_argument("--preset", default=preset, help=f"preset of agents/wm3c/presets.yaml (default {preset})")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config key (repeatable); unknown keys are errors",
    )
    p.add_argument("--seed", type=int, default=None, help="seed (same as --set seed=S)")
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--force", action="store_true", help="write the run into a folder that holds other files")
    p.add_argument(
        "--threads",
        type=_threads,
        default=1,
        help="torch intra-op CPU threads, or 'all' (every core this process may use); default 1",
    )
    p.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")


def _threads(text: str) -> int:
    """``--threads``: a positive count, or ``all`` for every core this process may run on."""
    if text == "all":
        return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an int >= 1 or 'all', got {text!r}")
    return value


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="wm3c", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("identify", help="train on CompSynth and measure block / imagination R^2")
    _common(p, "synthetic")
    p = sub.add_parser(
        "pretrain", help="collect Meta-World pixel episodes (expert + random), or read a dataset, and train offline"
    )
    _common(p, "tiny")
    p.add_argument("--split", default="wm3c", help="Meta-World split whose train tasks are collected (default wm3c)")
    p.add_argument("--episodes", type=int, default=None, help="episodes to collect (same as --set episodes=N)")
    p.add_argument(
        "--dataset",
        metavar="DIR",
        help="train on this dataset (`compenv dataset record --obs-mode pixels`) instead of collecting episodes",
    )
    p = sub.add_parser("intervene", help="swap the verb / object latents of two tasks and decode (image grid)")
    p.add_argument("run", help="a `wm3c train` (pixels) or `wm3c pretrain` run folder")
    p.add_argument("task_a")
    p.add_argument("task_b")
    p.add_argument("--out", default=None, help="PNG path (default: in the run folder)")
    p.add_argument("--force", action="store_true", help="replace an existing --out file")
    p.add_argument("--context", type=int, default=8, help="observed steps before the swap (default 8)")
    p.add_argument("--seed", type=int, default=0)
    p = sub.add_parser("train", help="train the agent online on the train tasks of a split (env steps)")
    _common(p, "tiny")
    p.add_argument("--split", default="wm3c", help="split whose train tasks are trained on (default wm3c)")
    p.add_argument("--tasks", default=None, help="comma-separated subset of the split's train tasks")
    p.add_argument("--steps", type=int, default=None, help="environment steps over all tasks (same as --set steps=N)")
    p.add_argument(
        "--env",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="environment setting, e.g. obs_mode=state (repeatable)",
    )
    p.add_argument("--device", default=None, help="auto (GPU when present), cpu or cuda (same as --set device=...)")
    p.add_argument("--mode", default="sync", choices=("sync", "async"), help="vector env mode (default sync)")
    p.add_argument(
        "--compile",
        default="auto",
        choices=("auto", "on", "off", "cudagraphs"),
        help="run the update's loops through torch.compile: auto (where inductor can, else eager with a "
        "one-line message), on (an error when it cannot), off, cudagraphs (GPU: CUDA graphs); default auto",
    )
    p.add_argument(
        "--precision",
        default="float32",
        choices=("float32", "bf16"),
        help="the update's arithmetic: float32, or bf16 autocast (for GPUs; default float32)",
    )
    p.add_argument(
        "--policy",
        default=None,
        choices=("mode", "sample"),
        help="how the agent acts when evaluated: its most likely action or a sample (same as --set eval_policy=...; "
        "default: the preset's)",
    )
    for name, what in (
        ("adapt", "adapt to one test task"),
        ("adapt-all", "adapt to every test task of the run's split"),
    ):
        p = sub.add_parser(name, help=f"{what}, evaluating after each budget (dynamics only; --full: everything)")
        p.add_argument("--checkpoint", required=True, help="a `wm3c train` run folder or its checkpoint.pt")
        if name == "adapt":
            p.add_argument("--task", required=True, help="the task to adapt to")
            p.add_argument("--steps", type=int, required=True, help="adaptation env steps (the largest budget)")
        else:
            p.add_argument("--tasks", default=None, help="comma-separated subset of the test tasks")
        p.add_argument(
            "--budgets",
            type=int,
            nargs="+",
            default=None,
            help="env-step budgets evaluated (0 = zero-shot; default: 0 and --steps)",
        )
        p.add_argument("--full", action="store_true", help="fine-tune every parameter (the baselines' protocol)")
        p.add_argument(
            "--zero-shot",
            default="map",
            choices=("map", "mean"),
            help="z of a task without a row: its tokens' map (default) or the mean train z",
        )
        p.add_argument("--episodes", type=int, default=10, help="evaluation episodes per task and budget")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--out", required=True, help="folder for adaptation.json / adaptation.md")
        p.add_argument("--force", action="store_true", help="write into an --out folder holding other files")
        p.add_argument("--threads", type=_threads, default=1, help="torch CPU threads, or 'all' (default 1)")
        p.add_argument("--device", default="cpu", help="cpu or cuda")
    p = sub.add_parser(
        "plot", help="learning curves of training runs (`wm3c train`, `mtsac train`; train and test, per task)"
    )
    p.add_argument("runs", nargs="+", help="run folders; LABEL=RUN groups runs under a label (seeds of one agent)")
    p.add_argument("--out", required=True, help="PNG path (a per-task figure is written beside it)")
    p.add_argument("--force", action="store_true", help="replace existing figures")
    p.add_argument(
        "--metric",
        default="auto",
        choices=("auto", "success", "return"),
        help="what is drawn (auto: return for CompSynth, success otherwise)",
    )
    p.add_argument(
        "--references",
        metavar="DIR",
        help="draw the reference agents of a `compenv references` folder as lines (random, the best single "
        "and per-task constant action, the planner; CompMW: random, expert)",
    )
    p = sub.add_parser("summarize", help="mean and spread of several identify runs (JSON + markdown)")
    p.add_argument("runs", nargs="+", help="identify run folders")
    p.add_argument("--out", required=True, help="JSON file (a .md file of the same name is written too)")
    p.add_argument(
        "--figure",
        help="also draw the paper's figure 3 (block R^2, identification over training, imagination) as this PNG",
    )
    p.add_argument("--force", action="store_true", help="replace existing --out / --figure files")
    args = parser.parse_args(argv)
    if args.command == "plot":
        from agents.wm3c.curves import plot_runs, tasks_figure_path

        try:
            for path in (args.out, tasks_figure_path(args.out)):  # before any run is read
                check_output(path, folder=False, force=args.force)
            written = plot_runs(args.runs, args.out, args.metric, references=args.references)
        except (RunDirError, ValueError) as err:
            print(f"wm3c: error: {err}", file=sys.stderr)
            return 2
        print("wrote " + ", ".join(str(p) for p in written))
        return 0
    if args.command in ("adapt", "adapt-all"):
        return _adapt(args)
    if args.command == "summarize":
        from agents.wm3c.summarize import figure, load_runs, markdown, summarize, write, written_files

        try:
            for path in (*written_files(args.out), *([Path(args.figure)] if args.figure else [])):
                option = "--figure" if str(path) == args.figure else "--out"
                check_output(path, folder=False, force=args.force, option=option)
            summary = summarize(load_runs(args.runs))
        except ValueError as err:
            print(f"wm3c: error: {err}", file=sys.stderr)
            return 2
        write(summary, args.out)
        print(markdown(summary))
        if args.figure:
            print(f"wrote {figure(summary, args.figure)}")
        return 0

    import torch

    if args.command == "intervene":
        from agents.wm3c.intervene import intervene

        try:
            if args.out:
                check_output(args.out, folder=False, force=args.force)
            result = intervene(args.run, args.task_a, args.task_b, args.out, args.context, args.seed)
        except (ConfigError, RunDirError, CheckpointError, ValueError) as err:
            print(f"wm3c: error: {err}", file=sys.stderr)
            return 2
        print(json.dumps(result, indent=2))
        return 0

    from agents.wm3c.config import load_wm3c_config

    torch.set_num_threads(args.threads)
    overrides = list(args.overrides) + ([f"seed={args.seed}"] if args.seed is not None else [])
    if getattr(args, "episodes", None) is not None:
        overrides.append(f"episodes={args.episodes}")
    if args.command == "train":
        if args.steps is not None:
            overrides.append(f"steps={args.steps}")
        if args.device is not None:
            overrides.append(f"device={args.device}")
        if args.policy is not None:
            overrides.append(f"eval_policy={args.policy}")
    try:
        cfg = load_wm3c_config(args.preset, overrides)
        if args.command == "identify":
            from agents.wm3c.identify import identify

            result = identify(cfg, args.out, resume=args.resume, progress=not args.no_progress, force=args.force)
            print(result["block"].table())
            print(result["imagination"].table())
            s = result["summary"]
            print(
                f"diagonal min {s['diagonal_min']:.3f}, off-diagonal mean {s['off_diagonal_mean']:.3f}; "
                f"wrote {args.out}"
            )
        elif args.command == "train":
            import yaml

            from agents.wm3c.online import train

            env_kwargs = {}
            for pair in args.env:  # --env KEY=VALUE, the value read as YAML (64, true, state, {a: 1})
                key, sep, value = pair.partition("=")
                if not sep or not key:
                    raise ValueError(f"--env expects KEY=VALUE, got {pair!r}")
                env_kwargs[key] = yaml.safe_load(value)
            tasks = [t.strip() for t in args.tasks.split(",")] if args.tasks else None
            result = train(
                cfg,
                args.out,
                split=args.split,
                tasks=tasks,
                env_kwargs=env_kwargs,
                resume=args.resume,
                force=args.force,
                progress=not args.no_progress,
                vectorization_mode=args.mode,
                compile_mode=args.compile,
                precision=args.precision,
            )
            ev = result["eval"]
            scores = ", ".join(f"{k} {v:.3f}" for k, v in ev.items() if k.count("/") == 1) or "no evaluation"
            print(
                f"{result['env_steps']} env steps, {result['updates']} updates; {scores}; "
                f"replay {result['replay_bytes_per_step']:.0f} bytes/step; wrote {args.out}"
            )
        elif args.command == "pretrain":
            from agents.wm3c.pretrain import pretrain

            if args.dataset is not None and args.episodes is not None:
                raise ValueError("--episodes sets the episodes to collect; with --dataset every episode of it is used")

            result = pretrain(
                cfg,
                args.out,
                split=args.split,
                resume=args.resume,
                progress=not args.no_progress,
                force=args.force,
                dataset=args.dataset,
            )
            m = result["metrics"]
            print(
                f"trained on {result['episodes']} episodes; final loss/rep {m.get('loss/rep', float('nan')):.3f}; "
                f"wrote {args.out}"
            )
    except (ConfigError, RunDirError, CheckpointError, ValueError) as err:
        print(f"wm3c: error: {err}", file=sys.stderr)
        return 2
    return 0


def _adapt(args: argparse.Namespace) -> int:
    """``wm3c adapt`` / ``adapt-all``: compenv.evaluate_adaptation of the run's agent on test tasks."""
    import torch

    import compenv
    from compenv.io import atomic_write_text

    torch.set_num_threads(args.threads)
    try:
        check_output(args.out, marker=ADAPT_FILES[0], own=ADAPT_FILES, force=args.force)
        from agents.wm3c.agent import load_agent

        agent = load_agent(args.checkpoint, full=args.full, device=args.device, zero_shot=args.zero_shot)
        meta = agent.train_meta
        split = compenv.load_split(meta["split"])
        if args.command == "adapt":
            task = compenv.get_task(args.task).name
            tasks, top = [task], args.steps
        else:
            tasks = [t.strip() for t in args.tasks.split(",")] if args.tasks else None
            top = None
        budgets = sorted(set(args.budgets or [0, top or 0]))
        if top is not None and (top < 0 or budgets[-1] != top):
            raise ValueError(f"--steps must be >= 0 and the largest of --budgets, got {top} and {budgets}")
        report = compenv.evaluate_adaptation(
            agent, split, budgets=budgets, episodes=args.episodes, seed=args.seed, tasks=tasks, **meta["env_kwargs"]
        )
    except (ConfigError, RunDirError, CheckpointError, ValueError) as err:
        print(f"wm3c: error: {err}", file=sys.stderr)
        return 2
    report.to_json(f"{args.out}/adaptation.json")
    atomic_write_text(f"{args.out}/adaptation.md", report.table() + "\n")
    print(report.table())
    print(f"wrote {args.out}/adaptation.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
