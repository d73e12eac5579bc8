"""``mtsac``: train MT-SAC on a split, adapt a checkpoint to test tasks.

mtsac train --split wm3c --preset tiny --steps 400 --out runs/mtsac-tiny [--set k=v ...] [--resume]
mtsac adapt --checkpoint runs/mtsac-tiny --task door-open --steps 1000 [--episodes 10]
mtsac adapt-all --checkpoint runs/mtsac-tiny --steps 1000 [--budgets 0 500 1000]
mtsac migrate PATH [PATH ...] [--dry-run] [--force]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from agents.common import CheckpointError, ConfigError, RunDirError, load_config
from agents.common.migrate import add_migrate_parser, migrate_command
from agents.mtsac.config import PRESETS, PRESETS_FILE, MTSACConfig


def _train(args: argparse.Namespace) -> int:
    from agents.mtsac.train import train

    overrides = list(args.set or [])
    if args.split is not None:
        overrides.append(f"split={args.split}")
    if args.steps is not None:
        overrides.append(f"steps={args.steps}")
    cfg = load_config(MTSACConfig, PRESETS_FILE, args.preset, overrides)
    run = train(cfg, args.out, resume=args.resume, force=args.force)
    for phase in ("train", "test"):
        path = run.path / "eval" / f"{phase}.md"
        print(f"\n{phase} tasks ({path}):\n{path.read_text()}")
    print(f"run folder: {run.path}")
    return 0


def _adapt(args: argparse.Namespace, tasks: list[str] | None) -> int:
    import compenv
    from agents.common.run import ADAPT_FILES
    from agents.mtsac.agent import load_agent
    from agents.mtsac.model import read_checkpoint
    from agents.mtsac.train import env_settings, resolve_tasks
    from compenv.io import atomic_write_text, check_output

    agent = load_agent(args.checkpoint)
    cfg = agent.cfg
    if tasks is None:
        tasks = resolve_tasks(cfg, "test")
    _, _, run = read_checkpoint(args.checkpoint)
    default_dir = (run.path if run else Path(args.checkpoint).parent) / "adapt"
    out = Path(args.out) if args.out else default_dir / ("all" if len(tasks) > 1 else tasks[0])
    check_output(out, marker=ADAPT_FILES[0], own=ADAPT_FILES, force=args.force)  # before any fine-tuning
    budgets = sorted(set(args.budgets or [0, args.steps]))
    if args.steps < 1 or budgets[-1] != args.steps:
        raise ValueError(f"--steps must be >= 1 and the largest of --budgets, got {args.steps} and {budgets}")
    report = compenv.evaluate_adaptation(
        agent, cfg.split, budgets=budgets, episodes=args.episodes, seed=args.seed, tasks=tasks, **env_settings(cfg)
    )
    report.to_json(out / "adaptation.json")
    atomic_write_text(out / "adaptation.md", report.table() + "\n")
    print(report.table())
    print(f"\nwritten: {out / 'adaptation.json'}, {out / 'adaptation.md'}")
    print(json.dumps({"auc": report.auc()}, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mtsac", description="Multi-task pixel SAC (SB3) on the compenv splits.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("train", help="train on a split's train tasks into a run folder")
    p.add_argument("--split", default=None, help="split name or file (default: the preset's, wm3c)")
    p.add_argument("--preset", default="small", choices=PRESETS)
    p.add_argument("--steps", type=int, default=None, help="environment steps over all tasks (default: preset's)")
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config key (repeatable)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--force", action="store_true", help="write the run into a folder that holds other files")

    for name, helptext in (("adapt", "fine-tune on one test task"), ("adapt-all", "fine-tune on every test task")):
        p = sub.add_parser(name, help=f"{helptext} (full fine-tuning), evaluating along the way")
        p.add_argument("--checkpoint", required=True, help="run folder or checkpoint file")
        if name == "adapt":
            p.add_argument("--task", required=True, help="a test task of the run's split")
        p.add_argument("--steps", type=int, required=True, help="fine-tuning steps per task")
        p.add_argument(
            "--budgets", type=int, nargs="*", help="evaluate after these many steps (default: 0 and --steps)"
        )
        p.add_argument("--episodes", type=int, default=10, help="evaluation episodes per task and budget")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--out", default=None, help="folder for the report (default: RUN/adapt/TASK or RUN/adapt/all)")
        p.add_argument("--force", action="store_true", help="write into an --out folder holding other files")
    add_migrate_parser(sub, "mtsac")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "train":
            return _train(args)
        if args.command == "migrate":
            from agents.mtsac.migrate import MIGRATION

            return migrate_command(args, MIGRATION)
        if args.command == "adapt":
            return _adapt(args, [args.task])
        return _adapt(args, None)
    except (ConfigError, CheckpointError, RunDirError, ValueError) as err:
        print(f"mtsac {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
