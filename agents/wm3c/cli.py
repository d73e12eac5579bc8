"""``wm3c``: the WM3C world model's command line.

wm3c identify --preset synthetic --out DIR [--seed S] [--set key=value ...] [--resume]
"""

from __future__ import annotations

import argparse
import json
import sys

from agents.common import ConfigError, RunDirError
from agents.common.checkpoint import CheckpointError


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
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="wm3c", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("identify", help="train on CompSynth and measure block / imagination R^2")
    _common(p, "synthetic")
    p = sub.add_parser("pretrain", help="collect Meta-World pixel episodes (expert + random) and train offline")
    _common(p, "tiny")
    p.add_argument("--split", default="wm3c", help="Meta-World split whose train tasks are collected (default wm3c)")
    p.add_argument("--episodes", type=int, default=None, help="episodes to collect (same as --set episodes=N)")
    p = sub.add_parser("intervene", help="swap the verb / object latents of two tasks and decode (image grid)")
    p.add_argument("run", help="a `wm3c pretrain` run folder")
    p.add_argument("task_a")
    p.add_argument("task_b")
    p.add_argument("--out", default=None, help="PNG path (default: in the run folder)")
    p.add_argument("--context", type=int, default=8, help="observed steps before the swap (default 8)")
    p.add_argument("--seed", type=int, default=0)
    p = sub.add_parser("summarize", help="mean and spread of several identify runs (JSON + markdown)")
    p.add_argument("runs", nargs="+", help="identify run folders")
    p.add_argument("--out", required=True, help="JSON file (a .md file of the same name is written too)")
    args = parser.parse_args(argv)
    if args.command == "summarize":
        from agents.wm3c.summarize import load_runs, markdown, summarize, write

        try:
            summary = summarize(load_runs(args.runs))
        except ValueError as err:
            print(f"wm3c: error: {err}", file=sys.stderr)
            return 2
        write(summary, args.out)
        print(markdown(summary))
        return 0

    import torch

    if args.command == "intervene":
        from agents.wm3c.pixels import intervene

        try:
            result = intervene(args.run, args.task_a, args.task_b, args.out, args.context, args.seed)
        except (ConfigError, RunDirError, CheckpointError, ValueError) as err:
            print(f"wm3c: error: {err}", file=sys.stderr)
            return 2
        print(json.dumps(result, indent=2))
        return 0

    from agents.wm3c.config import load_wm3c_config

    torch.set_num_threads(max(1, args.threads))
    overrides = list(args.overrides) + ([f"seed={args.seed}"] if args.seed is not None else [])
    if getattr(args, "episodes", None) is not None:
        overrides.append(f"episodes={args.episodes}")
    try:
        cfg = load_wm3c_config(args.preset, overrides)
        if args.command == "identify":
            from agents.wm3c.identify import identify

            result = identify(cfg, args.out, resume=args.resume, progress=not args.no_progress)
            print(result["block"].table())
            print(result["imagination"].table())
            s = result["summary"]
            print(
                f"diagonal min {s['diagonal_min']:.3f}, off-diagonal mean {s['off_diagonal_mean']:.3f}; "
                f"wrote {args.out}"
            )
        elif args.command == "pretrain":
            from agents.wm3c.pixels import pretrain

            result = pretrain(cfg, args.out, split=args.split, resume=args.resume, progress=not args.no_progress)
            m = result["metrics"]
            print(
                f"trained on {result['episodes']} episodes; final loss/rep {m.get('loss/rep', float('nan')):.3f}; "
                f"wrote {args.out}"
            )
    except (ConfigError, RunDirError, CheckpointError, ValueError) as err:
        print(f"wm3c: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
