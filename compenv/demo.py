"""The main job until the evaluation protocol lands: a picture of every task, and the scripted
expert against a random agent on a few tasks of the WM3C split, with their success."""

from __future__ import annotations

import json
import time
from pathlib import Path

import compenv
from compenv._io import atomic_write_text
from compenv.gallery import render_grid
from compenv.reference import ExpertAgent, RandomAgent, run_episode

DEMO_TASKS = ("door-open", "drawer-close", "button-press", "handle-press-side", "coffee-button")


def main(out_dir: str = "results/demo", episodes: int = 1) -> int:
    out = Path(out_dir)
    start = time.perf_counter()
    everything = [t.name for t in compenv.tasks(family="metaworld")]
    grid = render_grid(everything, out / "all_tasks.png", size=96)
    print(f"wrote {grid} (all {len(everything)} CompMW tasks, first frame, corner4 camera)")
    split = compenv.load_split("wm3c")
    rows = []
    print(f"\n{'task':20s} {'kind':14s} {'agent':7s} {'success':>8s} {'return':>8s} {'first success':>14s}")
    for name in DEMO_TASKS:
        env = compenv.make(name)  # 64x64 pixels, as agents see it
        for agent in (ExpertAgent(), RandomAgent(seed=0)):
            for ep in range(episodes):
                r = run_episode(env, agent, seed=ep)
                r.update(agent=agent.name, kind=split.kind(name), episode=ep)
                rows.append(r)
                first = r["first_success_step"] if r["first_success_step"] is not None else "-"
                print(
                    f"{name:20s} {r['kind']:14s} {agent.name:7s} {str(r['success']):>8s} "
                    f"{r['return']:8.1f} {first!s:>14s}"
                )
        env.close()
    atomic_write_text(out / "episodes.json", json.dumps(rows, indent=2))
    for agent in ("expert", "random"):
        mine = [r for r in rows if r["agent"] == agent]
        print(f"{agent}: {sum(r['success'] for r in mine)}/{len(mine)} episodes succeeded")
    print(f"\nwrote {out / 'episodes.json'} in {time.perf_counter() - start:.0f}s")
    return 0
