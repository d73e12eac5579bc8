"""``compenv dataset record`` and ``compenv dataset load``: the parser and the commands (called by
:mod:`compenv.cli`, which hands in its ``--env KEY=VALUE`` parser)."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable, Sequence
from typing import Any

from compenv._checks import comma_list
from compenv.datasets.read import load, summary
from compenv.datasets.record import OBS_MODES, record
from compenv.tasks.catalog import PHASES

__all__ = ["add_parser", "format_summary"]


def add_parser(sub: Any, parse_env: Callable[[Sequence[str]], dict]) -> None:
    """Add ``dataset`` with its ``record`` and ``load`` subcommands to the ``compenv`` parser's ``sub``."""
    p = sub.add_parser("dataset", help="offline datasets in Minari's format: record a split's episodes, load one")
    commands = p.add_subparsers(dest="dataset_command", required=True)

    r = commands.add_parser(
        "record", help="record episodes of every task of a split's phase with an agent, as a Minari dataset"
    )
    r.add_argument(
        "--agent",
        required=True,
        help="what `compenv eval --agent` takes: expert, random, PLUGIN:ARG (e.g. mtsac:runs/NAME) or MODULE:FACTORY",
    )
    r.add_argument("--split", default="wm3c", help="Meta-World split name or YAML file (default wm3c)")
    r.add_argument("--phase", default="train", choices=PHASES, help="whose tasks are recorded (default train)")
    r.add_argument("--tasks", metavar="A,B", help="only these tasks of the phase, comma-separated (default all)")
    r.add_argument("--episodes", type=int, required=True, help="episodes per task")
    r.add_argument("--out", required=True, metavar="DIR", help="the dataset folder (DIR/data holds Minari's files)")
    r.add_argument("--seed", type=int, default=0, help="fixes the episodes (and the random agent's actions); default 0")
    r.add_argument("--obs-mode", default="pixels", choices=OBS_MODES, help="observations stored (default pixels)")
    r.add_argument("--max-steps", type=int, help="cut each episode after this many steps (default: the whole episode)")
    r.add_argument("--env", action="append", metavar="KEY=VALUE", help="environment setting, e.g. size=64")
    r.add_argument("--author", help="the dataset's author (Minari metadata)")
    r.add_argument("--description", help="the dataset's description (Minari metadata)")
    r.add_argument("--force", action="store_true", help="replace a dataset already at --out")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.set_defaults(func=lambda args: _cmd_record(args, parse_env))

    r = commands.add_parser(
        "load", help="check a dataset and print its summary: episodes, steps, tasks, success, bytes"
    )
    r.add_argument("path", metavar="DIR", help="a dataset folder (what `dataset record --out` wrote)")
    r.add_argument("--json", action="store_true", help="print the summary as JSON")
    r.set_defaults(func=_cmd_load)


def _cmd_record(args: argparse.Namespace, parse_env: Callable[[Sequence[str]], dict]) -> int:
    out = record(
        args.agent,
        args.split,
        out=args.out,
        phase=args.phase,
        tasks=comma_list(args.tasks),
        episodes=args.episodes,
        seed=args.seed,
        obs_mode=args.obs_mode,
        max_steps=args.max_steps,
        force=args.force,
        progress=not args.no_progress,
        author=args.author,
        description=args.description,
        **parse_env(args.env or []),
    )
    print(format_summary(summary(load(out))))
    print(f"\nwrote {out}")
    return 0


def _cmd_load(args: argparse.Namespace) -> int:
    info = summary(load(args.path), progress=True)
    print(json.dumps(info, indent=2) if args.json else format_summary(info))
    return 0


def format_summary(info: dict[str, Any]) -> str:
    """A dataset's summary (:func:`compenv.datasets.summary`) as a few lines and a per-task table."""
    lines = [
        f"dataset {info['path']}",
        f"  {info['agent']} on the {info['phase']} tasks of split {info['split']}, seed {info['seed']}, "
        f"obs {info['obs_mode']} {info['observation_space']}",
        f"  {info['episodes']} episodes, {info['steps']} steps, success rate {info['success_rate']:.3f}",
        f"  {info['bytes']:,} bytes ({info['bytes_per_step']:,.0f} per step), Minari {info['data_format']}, "
        f"{'JPEG-encoded images (lossy)' if info['jpeg_encoding'] else 'raw arrays (lossless)'}",
        "",
        f"{'task':<24} {'episodes':>8} {'steps':>8} {'success':>8}",
    ]
    for name, row in info["tasks"].items():
        lines.append(f"{name:<24} {row['episodes']:>8} {row['steps']:>8} {row['success_rate']:>8.3f}")
    return "\n".join(lines)
