"""MT-SAC with one task against Stable-Baselines3's own SAC, side by side on the same CompMW task.

Both agents train from Meta-World's 39-float state on the suite's env (``obs_mode="state"``, the
same ``action_repeat``), for the same env-step budget and training seeds, and are evaluated every
``--eval-every`` env steps on the same fresh episodes (``compenv.evaluate`` with ``--eval-seed``,
greedy actions). MT-SAC is ``mtsac train --preset state`` with ``train_tasks=[TASK]`` (overrides:
``--mtsac-set``); SAC is ``SAC("MlpPolicy", env)`` with SB3's defaults (overrides: ``--sac-set``).

Writes ``OUT/results.csv`` (one row per agent, task, seed and evaluation step) and
``OUT/curves.png`` (success vs env steps, one panel per task, one line per seed); MT-SAC's run
folders go under ``OUT/runs/``. ``--resume`` keeps the rows already in ``OUT/results.csv`` and
runs only the (agent, task, seed) triples it lacks, so that one folder gathers several variants.

    python benchmarks/mtsac_vs_sac.py --out /tmp/cmp --tasks button-press --seeds 1 2 3
    python benchmarks/mtsac_vs_sac.py --out /tmp/cmp --resume --agents mtsac --mtsac-set learning_starts=100
    python benchmarks/mtsac_vs_sac.py --plot /tmp/cmp/results.csv     # redraw the figure only
    python benchmarks/mtsac_vs_sac.py --summary /tmp/cmp/results.csv /tmp/other/results.csv

``--summary`` prints, per (agent, task) and seed, the mean success over the run's evaluations,
its last evaluation and the first evaluation step at ``--reach`` or more (``-``: none), and each
row's mean over the seeds, as a markdown table; a run folder gets it as ``OUT/summary.md``.
"""

from __future__ import annotations

import argparse
import csv
import io
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

AGENTS = ("mtsac", "sac")
FIELDS = ("agent", "task", "seed", "step", "success", "return", "episodes", "wall_s", "commit")


def commit() -> str:
    """The git commit of the code that runs (``unknown`` outside a checkout)."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).parent, capture_output=True, text=True
        )
        return out.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def parse_sets(pairs: list[str] | None, flag: str) -> dict[str, Any]:
    """``KEY=VALUE`` pairs (values read as YAML scalars) as a dict; a pair without ``=`` is an error."""
    import yaml

    out: dict[str, Any] = {}
    for pair in pairs or []:
        key, sep, text = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"{flag} takes KEY=VALUE, got {pair!r}")
        out[key] = yaml.safe_load(text) if text.strip() else ""
    return out


def label(agent: str, overrides: dict[str, Any]) -> str:
    """The agent's name in the CSV: ``mtsac`` or ``mtsac[learning_starts=100]``."""
    if not overrides:
        return agent
    return agent + "[" + ",".join(f"{k}={v}" for k, v in sorted(overrides.items())) + "]"


def eval_rows(report: Any, name: str, task: str, *, seed: int, step: int, wall: float, sha: str) -> dict[str, Any]:
    episodes = report.episodes
    return {
        "agent": name,
        "task": task,
        "seed": seed,
        "step": step,
        "success": float(np.mean([r.success for r in episodes])),
        "return": float(np.mean([r.episode_return for r in episodes])),
        "episodes": len(episodes),
        "wall_s": round(wall, 1),
        "commit": sha,
    }


def run_mtsac(task: str, seed: int, args: argparse.Namespace, overrides: dict[str, Any], out: Path) -> list[dict]:
    """One MT-SAC run through ``agents.mtsac.train.train``; its periodic evaluations as rows."""
    from agents.common import load_config
    from agents.mtsac.config import PRESETS_FILE, MTSACConfig
    from agents.mtsac.train import train

    sets = {
        "train_tasks": [task],
        "test_tasks": [args.test_task],
        "steps": args.steps,
        "seed": seed,
        "eval_seed": args.eval_seed,
        "eval_every": args.eval_every,
        "eval_episodes": args.eval_episodes,
        "final_eval_episodes": args.eval_episodes,
        "action_repeat": args.action_repeat,
        "checkpoint_every": 0,
        "save_replay": False,
        "torch_threads": args.threads,
        "log_every": args.eval_every,
    }
    sets.update(overrides)
    cfg = load_config(MTSACConfig, PRESETS_FILE, "state", sets)
    t0 = time.perf_counter()
    run = train(cfg, out)
    wall = time.perf_counter() - t0
    rows = []
    import compenv

    for path in sorted((run.path / "evals").glob("step*-train.json")):
        step = int(path.name[4:13])
        report = compenv.Report.from_json(path)
        name = label("mtsac", overrides)
        rows.append(eval_rows(report, name, task, seed=seed, step=step, wall=wall, sha=args.commit))
    return rows


def run_sac(task: str, seed: int, args: argparse.Namespace, overrides: dict[str, Any]) -> list[dict]:
    """One SB3 SAC run on ``compenv.make(task, obs_mode="state")``, evaluated every ``eval_every`` steps."""
    import torch as th
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm import tqdm

    import compenv

    th.set_num_threads(args.threads)
    env_kwargs = {"obs_mode": "state", "action_repeat": args.action_repeat}
    env = compenv.make(task, **env_kwargs)
    kwargs: dict[str, Any] = {"buffer_size": args.steps, "seed": seed, "device": "cpu", "verbose": 0}
    kwargs.update(overrides)
    model = SAC("MlpPolicy", env, **kwargs)
    rows: list[dict] = []
    t0 = time.perf_counter()
    name = label("sac", overrides)

    class Evaluate(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.bar = tqdm(total=args.steps, desc=f"sac {task} seed {seed}", unit="step", dynamic_ncols=True)

        def _on_step(self) -> bool:
            self.bar.update(1)
            step = self.model.num_timesteps
            if step % args.eval_every == 0:
                report = compenv.evaluate(
                    self.model,
                    "wm3c",
                    phase="train",
                    tasks=[task],
                    episodes=args.eval_episodes,
                    seed=args.eval_seed,
                    run=f"seed{seed}",
                    progress=False,
                    **env_kwargs,
                )
                wall = time.perf_counter() - t0
                rows.append(eval_rows(report, name, task, seed=seed, step=step, wall=wall, sha=args.commit))
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    try:
        model.learn(total_timesteps=args.steps, callback=Evaluate())
    finally:
        env.close()
    wall = time.perf_counter() - t0
    for row in rows:
        row["wall_s"] = round(wall, 1)
    return rows


def read_rows(path: Path) -> list[dict[str, Any]]:
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    for row in rows:
        row["seed"], row["step"], row["episodes"] = int(row["seed"]), int(row["step"]), int(row["episodes"])
        row["success"], row["return"], row["wall_s"] = float(row["success"]), float(row["return"]), float(row["wall_s"])
    return rows


def write_rows(path: Path, rows: list[dict[str, Any]]) -> None:
    from compenv.io import atomic_write_text

    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=FIELDS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buffer.getvalue())


def plot(rows: list[dict[str, Any]], path: Path) -> Path:
    """Success vs env steps: one panel per task, one line per (agent, seed), one colour per agent."""
    from compenv.io import pyplot, write_png

    plt = pyplot()
    tasks = sorted({r["task"] for r in rows})
    agents = sorted({r["agent"] for r in rows})
    fig, axes = plt.subplots(1, len(tasks), figsize=(5.5 * len(tasks), 4), squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    styles = ["-", "--", ":", "-."]
    for ax, task in zip(axes[0], tasks, strict=True):
        for i, agent in enumerate(agents):
            seeds = sorted({r["seed"] for r in rows if r["task"] == task and r["agent"] == agent})
            for j, seed in enumerate(seeds):
                pts = sorted(
                    (r["step"], r["success"]) for r in rows if (r["task"], r["agent"], r["seed"]) == (task, agent, seed)
                )
                xs, ys = zip(*pts, strict=True)
                ax.plot(
                    xs,
                    ys,
                    styles[j % len(styles)],
                    color=colours[i % len(colours)],
                    marker="o",
                    ms=3,
                    label=f"{agent} seed {seed}",
                )
        ax.set_title(task)
        ax.set_xlabel("env steps")
        ax.set_ylabel("success (greedy, fresh episodes)")
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    out = write_png(fig, path)
    plt.close(fig)
    return out


def summary(rows: list[dict[str, Any]], reach: float = 0.8) -> str:
    """The markdown table of ``--summary``: one row per (agent, task), one column per seed, then the mean.

    A cell is ``mean / last / first``: the mean success over the run's evaluations, the success at
    its last evaluation, and the first evaluation step with success >= ``reach`` (``-``: none).
    The mean column averages the cells' first numbers over the seeds that row has.
    """
    runs: dict[tuple[str, str, int], list[tuple[int, float]]] = {}
    for r in rows:
        runs.setdefault((r["agent"], r["task"], int(r["seed"])), []).append((int(r["step"]), float(r["success"])))
    seeds = sorted({seed for _, _, seed in runs})
    lines = [
        "| agent | task | " + " | ".join(f"seed {s}" for s in seeds) + " | mean |",
        "|---|---|" + "---|" * (len(seeds) + 1),
    ]
    for agent, task in sorted({(a, t) for a, t, _ in runs}):
        cells, means = [], []
        for seed in seeds:
            points = sorted(runs.get((agent, task, seed), []))
            if not points:
                cells.append("")
                continue
            mean = float(np.mean([v for _, v in points]))
            first = next((step for step, v in points if v >= reach), None)
            reached = "-" if first is None else (f"{first // 1000}k" if first % 1000 == 0 else str(first))
            cells.append(f"{mean:.2f} / {points[-1][1]:.1f} / {reached}")
            means.append(mean)
        lines.append(f"| {agent} | {task} | " + " | ".join(cells) + f" | {np.mean(means):.2f} |")
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--out", help="output folder (results.csv, curves.png, runs/)")
    p.add_argument("--plot", metavar="CSV", help="only redraw the figure of this results.csv (next to it)")
    p.add_argument("--summary", metavar="CSV", nargs="+", help="only print the summary table of these results.csv")
    p.add_argument("--reach", type=float, default=0.8, help="the success of the summary's first-step column")
    p.add_argument("--tasks", nargs="+", default=["button-press"], help="CompMW train tasks of the wm3c split")
    p.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3], help="training seeds")
    p.add_argument("--agents", nargs="+", default=list(AGENTS), choices=AGENTS)
    p.add_argument("--steps", type=int, default=20_000, help="env steps per run")
    p.add_argument("--eval-every", type=int, default=2_000, help="env steps between evaluations")
    p.add_argument("--eval-episodes", type=int, default=10, help="episodes per evaluation")
    p.add_argument(
        "--eval-seed", type=int, default=1000, help="seed of the evaluation episodes (the same for every run)"
    )
    p.add_argument("--action-repeat", type=int, default=2)
    p.add_argument("--test-task", default="door-open", help="MT-SAC's final test evaluation (one wm3c test task)")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--mtsac-set", action="append", metavar="KEY=VALUE", help="MT-SAC config override (repeatable)")
    p.add_argument("--sac-set", action="append", metavar="KEY=VALUE", help="SB3 SAC keyword override (repeatable)")
    p.add_argument("--resume", action="store_true", help="keep OUT/results.csv and run the missing triples only")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.plot:
            print(plot(read_rows(Path(args.plot)), Path(args.plot).with_name("curves.png")))
            return 0
        if args.summary:
            missing = [p for p in args.summary if not Path(p).is_file()]
            if missing:
                raise ValueError(f"--summary: no such file: {', '.join(missing)}")
            print(summary([r for p in args.summary for r in read_rows(Path(p))], args.reach), end="")
            return 0
        if not args.out:
            raise ValueError("give --out (or --plot CSV)")
        for name in ("steps", "eval_every", "eval_episodes", "action_repeat", "threads"):
            if getattr(args, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
        if args.steps % args.eval_every:
            raise ValueError(f"--steps ({args.steps}) must be a multiple of --eval-every ({args.eval_every})")
        import compenv

        train = compenv.load_split("wm3c").train
        bad = [t for t in args.tasks if t not in train]
        if bad:
            raise ValueError(f"--tasks {bad} are not wm3c train tasks; allowed: {list(train)}")
        mt_sets, sac_sets = parse_sets(args.mtsac_set, "--mtsac-set"), parse_sets(args.sac_set, "--sac-set")
        out = Path(args.out)
        csv_path = out / "results.csv"
        if out.exists() and any(out.iterdir()) and not args.resume:
            raise ValueError(f"{str(out)!r} is not empty: give --resume to add to it, or another --out")
        out.mkdir(parents=True, exist_ok=True)
        rows = read_rows(csv_path) if csv_path.exists() else []
        done = {(r["agent"], r["task"], r["seed"]) for r in rows}
        args.commit = commit()
        os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
        for task in args.tasks:
            for seed in args.seeds:
                for agent in args.agents:
                    sets = mt_sets if agent == "mtsac" else sac_sets
                    name = label(agent, sets)
                    if (name, task, seed) in done:
                        continue
                    print(f"== {name} on {task}, seed {seed}", flush=True)
                    if agent == "mtsac":
                        folder = out / "runs" / f"{name}-{task}-s{seed}"
                        if folder.exists():
                            raise ValueError(
                                f"{str(folder)!r} holds an unfinished run (not in results.csv): remove it to rerun"
                            )
                        new = run_mtsac(task, seed, args, mt_sets, folder)
                    else:
                        new = run_sac(task, seed, args, sac_sets)
                    rows.extend(new)
                    write_rows(csv_path, rows)
                    last = new[-1] if new else {}
                    print(
                        f"   success at {last.get('step')}: {last.get('success')}  ({last.get('wall_s')} s)", flush=True
                    )
        if rows:
            print(plot(rows, out / "curves.png"))
            from compenv.io import atomic_write_text

            print(atomic_write_text(out / "summary.md", summary(rows, args.reach)))
        print(csv_path)
        return 0
    except ValueError as err:
        print(f"mtsac_vs_sac: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
