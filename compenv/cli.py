"""The ``compenv`` command: list tasks, check split files, render, and run the demo."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from compenv.catalog import PHASES, tasks
from compenv.splits import SplitError, available_splits, load_split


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


def _cmd_render(args: argparse.Namespace) -> int:
    from compenv.gallery import render_grid

    if not args.grid:
        print("give --grid OUT.png (videos of single tasks come with the evaluation protocol)", file=sys.stderr)
        return 2
    if args.split:
        split = load_split(args.split)
        names, kinds = [t.name for t in split.tasks()], dict(split.kinds)
    else:
        names, kinds = [t.name for t in tasks(family="metaworld")], None
    out = render_grid(
        names, args.grid, size=args.size, columns=args.columns, seed=args.seed, kinds=kinds, render_quality=args.quality
    )
    print(f"wrote {out}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from compenv.demo import main as demo_main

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

    p = sub.add_parser("render", help="render a labelled grid of every task's first frame")
    p.add_argument("--grid", metavar="OUT.png", help="write the grid to this PNG")
    p.add_argument("--split", help="only this split's tasks, labelled with their kind")
    p.add_argument("--size", type=int, default=128, help="frame size in pixels (default 128)")
    p.add_argument("--columns", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quality", choices=("fast", "standard"), default="fast")
    p.set_defaults(func=_cmd_render)

    p = sub.add_parser("demo", help="the README's main job: grid of all tasks, expert vs random")
    p.add_argument("--out", default="results/demo", help="output folder (default results/demo)")
    p.add_argument("--episodes", type=int, default=1, help="episodes per task and agent (default 1)")
    p.set_defaults(func=_cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``compenv`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as err:
        parser.exit(2, f"compenv {args.command}: error: {err}\n")


if __name__ == "__main__":
    sys.exit(main())
