"""MT-SAC throughput on this machine, per preset: environment steps/s, gradient steps/s, and replay size.

For each preset (default: tiny and small), on that preset's train tasks (tiny: 2 tasks at 32x32;
small: the 18 wm3c train tasks at 64x64), one sync vector env with a sub-env per task:
  collect      env steps/s while the policy acts (random actions before learning starts are not
               timed), no updates: what rendering + acting costs
  update       gradient steps/s of MultiTaskSAC.train at the preset's batch size (augmentation,
               critic + encoder, actor, per-task temperatures, target update)
  learn        env steps/s and gradient steps/s of SB3's learn loop as training runs it
               (one vector step of every task, then gradient_steps updates)
  replay       bytes per transition of FrameReplayBuffer vs SB3's DictReplayBuffer (obs and
               next_obs stored separately), at the preset's image size

    python benchmarks/mtsac_throughput.py [--presets tiny small] [--seconds 10] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np
import torch as th
from stable_baselines3.common.buffers import DictReplayBuffer

from agents.common import load_config
from agents.mtsac.config import PRESETS_FILE, MTSACConfig
from agents.mtsac.envs import make_train_env
from agents.mtsac.model import build_model
from agents.mtsac.replay import FrameReplayBuffer
from agents.mtsac.train import resolve_tasks


def sb3_bytes_per_transition(model) -> float:
    n = 1000
    buf = DictReplayBuffer(n * model.n_envs, model.observation_space, model.action_space, "cpu", n_envs=model.n_envs)
    arrays = [*buf.observations.values(), *buf.next_observations.values(), buf.actions, buf.rewards, buf.dones]
    return sum(a.nbytes for a in [*arrays, buf.timeouts]) / (buf.buffer_size * buf.n_envs)


def measure(preset: str, seconds: float, threads: int | None = None) -> dict:
    cfg = load_config(MTSACConfig, PRESETS_FILE, preset)
    threads = threads or cfg.torch_threads or th.get_num_threads()
    th.set_num_threads(threads)
    tasks = resolve_tasks(cfg, "train")
    env = make_train_env(tasks, cfg.size, cfg.action_repeat)
    n = len(tasks)
    # fill the replay with enough transitions for a batch, then time each part
    warm = max(cfg.batch_size // n + 2, 8) * n
    model = build_model(cfg, env, n_temperatures=n, buffer_size=min(cfg.buffer_size, 20 * warm), learning_starts=warm)
    model.learn(warm, log_interval=None)
    try:
        # collect: the policy acts, no updates (learning_starts beyond the horizon)
        model.learning_starts = 10**12
        start, steps = time.perf_counter(), 0
        while time.perf_counter() - start < seconds:
            model.learn(n * 5, reset_num_timesteps=False, log_interval=None)
            steps += n * 5
        collect = steps / (time.perf_counter() - start)
        # update: gradient steps alone
        model.train(2, cfg.batch_size)
        start, grads = time.perf_counter(), 0
        while time.perf_counter() - start < seconds:
            model.train(5, cfg.batch_size)
            grads += 5
        update = grads / (time.perf_counter() - start)
        # learn: the training loop as `mtsac train` runs it
        model.learning_starts = 0
        start, n0, u0 = time.perf_counter(), model.num_timesteps, model._n_updates
        while time.perf_counter() - start < seconds:
            model.learn(n * 5, reset_num_timesteps=False, log_interval=None)
        elapsed = time.perf_counter() - start
        learn_env, learn_grad = (model.num_timesteps - n0) / elapsed, (model._n_updates - u0) / elapsed
    finally:
        env.close()
    return {
        "preset": preset,
        "tasks": n,
        "size": cfg.size,
        "batch_size": cfg.batch_size,
        "collect_env_steps_per_s": collect,
        "update_grad_steps_per_s": update,
        "learn_env_steps_per_s": learn_env,
        "learn_grad_steps_per_s": learn_grad,
        "torch_threads": threads,
        # at the preset's buffer size (the side store of final frames scales with it); np.zeros is lazy
        "replay_bytes_per_transition": FrameReplayBuffer(
            cfg.buffer_size,
            model.observation_space,
            model.action_space,
            device="cpu",
            n_envs=n,
            min_episode_length=500 // cfg.action_repeat,
        ).bytes_per_transition,
        "sb3_dict_replay_bytes_per_transition": sb3_bytes_per_transition(model),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--presets", nargs="+", default=["tiny", "small"])
    parser.add_argument("--seconds", type=float, default=10.0, help="time per measurement")
    parser.add_argument("--torch-threads", type=int, default=None, help="override the presets' torch_threads")
    parser.add_argument("--json", default=None, help="also write the rows as JSON here")
    args = parser.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, torch {th.__version__}")
    print(f"load average at start: {os.getloadavg()[0]:.2f}")
    rows = [measure(p, args.seconds, args.torch_threads) for p in args.presets]
    header = (
        "| preset | tasks | size | batch | threads | collect env steps/s | update grad steps/s | learn env steps/s "
        "| learn grad steps/s | replay B/transition | SB3 DictReplayBuffer B/transition | ratio |"
    )
    print(header)
    print("|" + "---|" * 12)
    for r in rows:
        ratio = r["sb3_dict_replay_bytes_per_transition"] / r["replay_bytes_per_transition"]
        cells = [r["preset"], r["tasks"], r["size"], r["batch_size"], r["torch_threads"]]
        cells += [f"{r[k]:.1f}" for k in ("collect_env_steps_per_s", "update_grad_steps_per_s")]
        cells += [f"{r[k]:.1f}" for k in ("learn_env_steps_per_s", "learn_grad_steps_per_s")]
        cells += [f"{r['replay_bytes_per_transition']:.0f}", f"{r['sb3_dict_replay_bytes_per_transition']:.0f}"]
        print("| " + " | ".join(str(c) for c in [*cells, f"{ratio:.2f}x"]) + " |")
    print(f"load average at end: {os.getloadavg()[0]:.2f}")
    if args.json:
        from compenv.io import atomic_write_text

        atomic_write_text(args.json, json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
