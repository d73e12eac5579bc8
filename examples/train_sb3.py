"""Train a Stable-Baselines3 model on a split's train tasks, for `compenv eval --agent sb3:ALGO:MODEL.zip`.

The newcomer's first agent (docs/agents-byo.md): one env per train task, from Meta-World's state
vector (``obs_mode=state``), side by side in SB3's ``DummyVecEnv``; every episode is of one task,
and the model does not know which (it sees the state, no tokens). A few minutes of PPO on a laptop
CPU is far from solving the tasks; the point is the path from a model to a report and the
leaderboard. Copy this file and change it: it uses only compenv's public names.

    python examples/train_sb3.py --split wm3c --steps 50000 --out ppo-wm3c.zip
    compenv eval --agent sb3:PPO:ppo-wm3c.zip --split wm3c --env obs_mode=state --out my-report.json
"""

from __future__ import annotations

import argparse
import sys
import time

import compenv
from compenv.io import OutputError, atomic_path, check_output

ALGOS = ("PPO", "SAC", "TD3", "A2C")  # those that act in CompMW's Box(4,) actions (DQN needs discrete ones)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--split", default="wm3c", help="split name or YAML file: trains on its train tasks (default wm3c)")
    p.add_argument("--tasks", metavar="A,B", help="only these train tasks, comma-separated")
    p.add_argument("--algo", default="PPO", choices=ALGOS, help="the SB3 algorithm (default PPO: fast per step)")
    p.add_argument("--steps", type=int, default=50_000, help="environment steps over all tasks (default 50000)")
    p.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    p.add_argument("--out", required=True, metavar="MODEL.zip", help="where the model is saved (atomically)")
    p.add_argument("--force", action="store_true", help="replace an existing --out file")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def train_tasks(split: compenv.Split, only: str | None) -> list[str]:
    names = [t.name for t in split.tasks("train")]
    if not only:
        return names
    chosen = [t.strip() for t in only.split(",") if t.strip()]
    missing = [t for t in chosen if t not in names]
    if missing or not chosen:
        raise ValueError(f"--tasks {only!r}: not train tasks of split {split.name!r}: {missing}; they are {names}")
    return chosen


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.steps < 1:
            raise ValueError(f"--steps must be >= 1, got {args.steps}")
        if not args.out.endswith(".zip"):
            raise ValueError(f"--out must end in .zip (SB3's model file), got {args.out!r}")
        check_output(args.out, folder=False, force=args.force)
        split = compenv.load_split(args.split)
        if split.family != "metaworld":
            raise ValueError(f"split {split.name!r} is of family {split.family!r}; this example trains on CompMW")
        names = train_tasks(split, args.tasks)
    except (ValueError, OutputError, FileNotFoundError) as err:
        print(f"train_sb3.py: error: {err}", file=sys.stderr)
        return 2

    import stable_baselines3
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    def env_of(task: str):
        return lambda: Monitor(compenv.make(task, obs_mode="state"))

    envs = DummyVecEnv([env_of(t) for t in names])
    envs.seed(args.seed)
    algo = getattr(stable_baselines3, args.algo)
    # PPO/A2C: a short rollout per env, so that a small --steps still updates the policy several times
    small = {"n_steps": max(8, min(250, args.steps // (4 * len(names))))} if args.algo in ("PPO", "A2C") else {}
    if args.algo == "PPO":
        small["batch_size"] = min(64, small["n_steps"] * len(names))
    model = algo("MlpPolicy", envs, seed=args.seed, device="cpu", verbose=0, **small)
    start = time.perf_counter()
    model.learn(total_timesteps=args.steps, progress_bar=not args.no_progress)
    envs.close()
    with atomic_path(args.out) as tmp:
        model.save(tmp)
    print(
        f"wrote {args.out}: {args.algo} trained {model.num_timesteps} steps on {len(names)} tasks of "
        f"{split.name!r} in {time.perf_counter() - start:.0f} s\n"
        f"evaluate it: compenv eval --agent sb3:{args.algo}:{args.out} --split {args.split} --env obs_mode=state "
        "--out my-report.json"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
