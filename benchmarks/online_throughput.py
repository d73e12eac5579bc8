"""Env steps/s and updates/s of ``wm3c train`` (acting, replay and updates together), and replay bytes per step.

Runs ``wm3c train`` itself, one subprocess per configuration, with evaluation off and a
checkpoint only at exit, and reads its ``metrics.jsonl``: a row holds the env step, the update
count and ``speed/updates_per_s`` (updates over wall seconds since the loop began), so the loop's
elapsed time at each row is ``updates / updates_per_s`` and the speed between two rows follows.
Reported per configuration:

  collect  env steps/s before the first update (the prefill: random actions, posterior kept in step)
  train    env steps/s and updates/s from the first row with updates to the last (the train ratio's
           steady state: acting, replay and ``updates per env step`` updates)
  CPU      the subprocess's user + system CPU seconds (all threads) per 1,000 env steps, whole run
           (start-up, imports and the prefill included): what a run costs on an idle core, which on
           a shared machine says more than the wall time
  bytes    ``replay/bytes_per_step`` of the last row, against one observation (a uint8 frame, or
           the float32 state vector) plus the per-step scalars (action, reward, continuation flag)

    python benchmarks/online_throughput.py --preset tiny --obs state pixels --tasks button-press,door-close \\
        --steps 800 [--set prefill=0 ...] [--device cpu|cuda] [--compile off on] [--json out.json]
    python benchmarks/online_throughput.py --split synthetic --tasks all --preset control --obs vector \\
        --steps 3000 --compile off on       # CompSynth: its observation is a vector, with no mode to pick

``--compile off on`` runs each configuration eagerly and compiled, one after the other; a compiled
run's first update (its compilation) is reported apart (``compile s``) and left out of its speeds.

Targets (issue 15): replay bytes per step at most 1.1x one uint8 frame plus scalars; on one GPU,
``paper`` at train ratio 500 at least 29 env steps/s (5M env steps in 2 days).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import compenv

CLI = "import sys; from agents.wm3c.cli import main; sys.exit(main(sys.argv[1:]))"
STATE_DIM, ACTION_DIM = 39, 4  # Meta-World's state vector and action


def _frame_and_scalars(obs: str, size: int) -> tuple[int, int]:
    """Bytes of one stored observation and of the per-step scalars (action, reward, continuation flag)."""
    if obs == "vector":  # CompSynth: float32 observation, one-hot action
        from compenv.envs.synthetic.config import N_ACTIONS, OBS_DIM

        return OBS_DIM * 4, N_ACTIONS * 4 + 4 + 1
    frame = STATE_DIM * 4 if obs == "state" else size * size * 3
    return frame, ACTION_DIM * 4 + 4 + 1  # float32 action and reward, uint8 continuation flag


def obs_settings(obs: str, preset: str, size: int) -> tuple[list[str], list[str]]:
    """``--env`` and ``--set`` arguments of an observation mode."""
    if obs == "vector":  # CompSynth's observation: no env option
        return [], ["encoder=mlp"]
    if obs == "state":
        return ["obs_mode=state"], ["encoder=mlp"]
    from agents.wm3c.config import load_wm3c_config

    if load_wm3c_config(preset).model.encoder == "mae":  # a -mae preset keeps its visual module
        return [f"size={size}"], [f"image_size={size}"]
    return [f"size={size}"], ["encoder=cnn", f"image_size={size}"]


def run_one(args: argparse.Namespace, obs: str, out: Path, compile_mode: str = "off") -> dict:
    env, sets = obs_settings(obs, args.preset, args.size)
    sets += ["eval_every=0", f"checkpoint_every={10**9}", f"log_every={args.log_every}"] + list(args.overrides)
    cmd = [sys.executable, "-c", CLI, "train", "--split", args.split, "--preset", args.preset]
    if args.tasks != "all":
        cmd += ["--tasks", args.tasks]
    cmd += ["--steps", str(args.steps), "--out", str(out), "--no-progress", "--device", args.device]
    cmd += ["--threads", str(args.threads), "--mode", args.mode, "--compile", compile_mode]
    cmd += ["--precision", args.precision]
    for e in env:
        cmd += ["--env", e]
    for s in sets:
        cmd += ["--set", s]
    shutil.rmtree(out, ignore_errors=True)  # a fresh run, not a resume
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    with open(out.with_name(out.name + ".log"), "w") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, text=True)
        try:
            proc.wait(timeout=args.time_limit)
            stopped = False
        except subprocess.TimeoutExpired:  # a time limit: stop it and measure what it logged
            proc.terminate()
            proc.wait()
            stopped = True
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode and not stopped:
        tail = out.with_name(out.name + ".log").read_text()[-3000:]
        raise SystemExit(f"wm3c train failed ({proc.returncode}):\n{' '.join(cmd)}\n{tail}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    metrics = out / "metrics.jsonl"
    lines = metrics.read_text().splitlines() if metrics.exists() else []
    rows = [json.loads(line) for line in lines if line.strip()]
    rows = [r for r in rows if r.get("speed/updates_per_s") is not None]
    if not rows:
        raise SystemExit(f"wm3c train logged no speed row in {wall:.0f} s (stopped: {stopped}): {' '.join(cmd)}")
    result = summarize(rows, obs, args, wall, cpu, " ".join(cmd))
    result["stopped_at_time_limit"] = stopped
    speed = json.loads((out / "run.json").read_text()).get("speed", {})
    result["compile"], result["compiled"] = compile_mode, bool(speed.get("active"))
    result["compile_s"] = speed.get("compile_s")  # the first update's wall time, left out of the speeds
    return result


def summarize(rows: list[dict], obs: str, args: argparse.Namespace, wall: float, cpu: float, cmd: str) -> dict:
    """Speeds between log rows (elapsed = updates / updates_per_s) and the replay's bytes per step."""
    last = rows[-1]
    frame, scalars = _frame_and_scalars(obs, args.size)
    out = {
        "preset": args.preset,
        "obs": obs,
        "tasks": args.tasks,
        "device": args.device,
        "env_steps": last["step"],
        "updates": last["train/updates"],
        "wall_s": wall,
        "cpu_s": cpu,
        "cpu_s_per_1k_env_steps": 1000 * cpu / last["step"],
        "replay_bytes_per_step": last["replay/bytes_per_step"],
        "frame_plus_scalars_bytes": frame + scalars,
        "replay_ratio": last["replay/bytes_per_step"] / (frame + scalars),
        "command": cmd,
    }
    trained = [r for r in rows if r["train/updates"] > 0 and r["speed/updates_per_s"] > 0]
    untrained = [r for r in rows if r["train/updates"] == 0]
    if trained:
        first = trained[0]
        t0 = first["train/updates"] / first["speed/updates_per_s"]
        t1 = last["train/updates"] / last["speed/updates_per_s"]
        if t1 > t0 and last is not first:
            out["train_env_steps_per_s"] = (last["step"] - first["step"]) / (t1 - t0)
            out["train_updates_per_s"] = (last["train/updates"] - first["train/updates"]) / (t1 - t0)
            out["updates_per_env_step"] = (last["train/updates"] - first["train/updates"]) / (
                last["step"] - first["step"]
            )
        # before the first row with updates the loop ran without training: t0 minus the time of
        # the updates already done at that row is an upper bound of the collect time
        if untrained:
            out["collect_env_steps_per_s_lower_bound"] = untrained[-1]["step"] / t0
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", default="tiny")
    parser.add_argument(
        "--obs",
        nargs="+",
        default=["state", "pixels"],
        choices=("state", "pixels", "vector"),
        help="Meta-World's state or pixels; vector for --split synthetic (CompSynth)",
    )
    parser.add_argument("--size", type=int, default=64, help="image size of the pixel runs (default 64)")
    parser.add_argument("--split", default="wm3c")
    parser.add_argument("--tasks", default="button-press,door-close", help="comma-separated train tasks, or all")
    parser.add_argument("--mode", default="sync", choices=("sync", "async"), help="vector env mode")
    parser.add_argument("--time-limit", type=float, default=None, help="stop a run after this many seconds")
    parser.add_argument("--steps", type=int, default=800, help="env steps per run (all tasks together)")
    parser.add_argument("--log-every", type=int, default=50, help="env steps between metric rows")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default=None, help="folder for the run folders (default: a temporary one)")
    parser.add_argument("--json", default=None)
    parser.add_argument(
        "--compile",
        nargs="+",
        default=["off"],
        choices=("auto", "on", "off", "cudagraphs"),
        help="one run per --compile value",
    )
    parser.add_argument("--precision", default="float32", choices=("float32", "bf16"))
    args = parser.parse_args()
    try:
        family = compenv.load_split(args.split).family
    except ValueError as err:
        parser.error(str(err))
    vector = family == "synthetic"  # CompSynth's observation is a vector
    wrong = [o for o in args.obs if (o == "vector") != vector]
    if wrong:
        allowed = "vector" if vector else "state or pixels"
        parser.error(f"--obs {' '.join(wrong)} does not go with --split {args.split}: its observation is {allowed}")
    results = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
        "load_average_start": os.getloadavg(),
        "rows": [],
    }
    print(
        "| preset | obs | compiled | env steps | updates | train env steps/s | train updates/s | CPU s / 1k env steps "
        "| wall s | compile s | replay bytes/step | vs obs + scalars |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(args.out) if args.out else Path(tmp)
        for obs in args.obs:
            for mode in args.compile:
                base.mkdir(parents=True, exist_ok=True)
                try:
                    r = run_one(args, obs, base / f"{args.preset}-{obs}-compile-{mode}", mode)
                except SystemExit as err:  # one failed mode (e.g. CUDA graphs) leaves the others' rows
                    if mode == "off" or len(args.compile) == 1:
                        raise
                    print(f"| {args.preset} | {obs} | --compile {mode} failed: {str(err)[-300:]!r} |", flush=True)
                    results["rows"].append({"preset": args.preset, "obs": obs, "compile": mode, "error": str(err)})
                    continue
                results["rows"].append(r)
                speed = r.get("train_env_steps_per_s", float("nan"))
                ups = r.get("train_updates_per_s", float("nan"))
                compile_s = f"{r['compile_s']:.0f}" if r.get("compile_s") is not None else "-"
                print(
                    f"| {args.preset} | {obs} | {r['compiled']} | {r['env_steps']} | {r['updates']} | {speed:.2f} "
                    f"| {ups:.3f} | {r['cpu_s_per_1k_env_steps']:.1f} | {r['wall_s']:.0f} | {compile_s} "
                    f"| {r['replay_bytes_per_step']:,.0f} | {r['replay_ratio']:.3f}x |",
                    flush=True,
                )
    results["load_average_end"] = os.getloadavg()
    start, end = results["load_average_start"][0], results["load_average_end"][0]
    print(f"load average (1 min) at start {start:.1f}, at end {end:.1f}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
