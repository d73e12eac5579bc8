"""Evaluation with and without batched acting (``act_batch``), side by side: episodes/s and acting time.

``compenv.evaluate`` calls ``agent.act_batch(obs, infos)`` once per step for all the tasks side by
side when the agent has it, instead of ``agent.act`` once per task (``batched=False``).
  mtsac      an MT-SAC policy of the given preset (untrained: acting costs what a trained one's does)
             on pixels, on TASKS (one sync vector env, 64x64 for the small preset)
  planner    the CompSynth planner (h = 4) on the 27 tasks of the synthetic split (no rendering:
             acting is nearly all of the cost)
For each: episodes/s of the whole evaluation, the share of its time spent in the agent's calls,
and whether both paths gave the same episodes.

    python benchmarks/batched_acting.py [--episodes 1] [--preset small] [--device cpu]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

import compenv

TASKS = ["door-open", "drawer-close", "button-press", "window-open", "faucet-close", "handle-press"]


class Timed:
    """Wraps an agent and adds up the time spent in its act / act_batch calls (its clones add to the same clock)."""

    def __init__(self, agent, batched: bool, clock: list[float] | None = None):
        self.agent, self.batched, self.clock = agent, batched, clock if clock is not None else [0.0]
        self.name = getattr(agent, "name", None) or agent.describe()
        if batched:
            self.start_batch = agent.start_batch
            self.act_batch = self._timed(agent.act_batch)
        self.act = self._timed(agent.act)
        if hasattr(agent, "reset"):
            self.reset = agent.reset

    @property
    def seconds(self) -> float:
        return self.clock[0]

    def clone(self) -> Timed:
        """What the evaluation loop copies for each env (or each chunk): a clone of the agent, on the same clock."""
        return Timed(self.agent.clone(), self.batched, self.clock)

    def _timed(self, fn):
        def call(*args):
            start = time.perf_counter()
            out = fn(*args)
            self.clock[0] += time.perf_counter() - start
            return out

        return call


def measure(agent, batched: bool, **evaluate_kwargs) -> tuple[float, float, compenv.Report]:
    timed = Timed(agent, batched)
    start = time.perf_counter()
    report = compenv.evaluate(timed, progress=False, batched=batched, **evaluate_kwargs)
    elapsed = time.perf_counter() - start
    return len(report.episodes) / elapsed, timed.seconds / elapsed, report


def mtsac_agent(preset: str, device: str):
    import torch as th

    from agents.common import load_config
    from agents.mtsac.agent import MTSACAgent
    from agents.mtsac.config import PRESETS_FILE, MTSACConfig
    from agents.mtsac.envs import make_train_env
    from agents.mtsac.model import build_model

    cfg = load_config(MTSACConfig, PRESETS_FILE, preset)
    th.set_num_threads(cfg.torch_threads or 1)
    env = make_train_env(TASKS, cfg.size, cfg.action_repeat)
    model = build_model(cfg, env, n_temperatures=len(TASKS), buffer_size=1000, learning_starts=10**9)
    env.close()
    model.policy.set_training_mode(False)
    return MTSACAgent(model.policy.to(device), cfg), cfg


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=1, help="episodes per task (default 1)")
    parser.add_argument("--preset", default="small", help="MT-SAC preset of the policy (default small)")
    parser.add_argument("--device", default="cpu", help="torch device of the MT-SAC policy (default cpu)")
    parser.add_argument("--skip", nargs="*", default=[], choices=["mtsac", "planner"])
    args = parser.parse_args()
    rows = []
    if "mtsac" not in args.skip:
        agent, cfg = mtsac_agent(args.preset, args.device)
        kwargs = dict(
            split="wm3c",
            phase="all",
            tasks=TASKS,
            episodes=args.episodes,
            size=cfg.size,
            action_repeat=cfg.action_repeat,
        )
        runs = {b: measure(agent, b, **kwargs) for b in (False, True)}
        rows.append((f"mtsac ({args.preset}, {cfg.size}x{cfg.size} pixels, {len(TASKS)} tasks)", runs))
    if "planner" not in args.skip:
        kwargs = dict(split="synthetic", phase="all", episodes=args.episodes * 4)
        planner = compenv.PlannerAgent()
        runs = {b: measure(planner, b, **kwargs) for b in (False, True)}
        rows.append(("planner (h=4, CompSynth, 27 tasks)", runs))
    print(
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, MUJOCO_GL="
        f"{os.environ.get('MUJOCO_GL')}, device {args.device}\n"
    )
    print(
        "| agent | per-env act: episodes/s | acting share | act_batch: episodes/s | acting share | speed-up "
        "| same episodes |\n|---|---|---|---|---|---|---|"
    )
    for name, runs in rows:
        (r0, s0, rep0), (r1, s1, rep1) = runs[False], runs[True]
        same = all(
            a.reset_seed == b.reset_seed and np.isclose(a.episode_return, b.episode_return, rtol=1e-4, atol=1e-4)
            for a, b in zip(rep0.episodes, rep1.episodes, strict=True)
        )
        print(f"| {name} | {r0:.3f} | {s0:.0%} | {r1:.3f} | {s1:.0%} | {r1 / r0:.2f}x | {same} |")


if __name__ == "__main__":
    main()
