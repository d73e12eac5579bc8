"""WM3C world-model updates/s, factorized vs unfactorized at the same total latent size, side by side.

Rows: preset (``tiny`` with the MLP encoder on 6-dim vectors, ``small`` with its CNN on 64x64
pixels) x variant:
  factorized     the full WM3C model (m = 3 components, token/task conditioning, masks, MINE)
  factorized-nomi the same without the MI estimators (``mutual_information=false``)
  unfactorized   the DreamerV3-like baseline (``factorized=false``: one latent of m x the sizes)

Each update is one world-model step (and one MINE step when MI is on) on a random batch of the
preset's ``batch_size x batch_length``; MI and sparsity terms are active (the step counter is set
past their switches). Target: factorized at most 1.3x the time per update of unfactorized.

Full-agent rows (``--agent``): one update is what ``wm3c train`` runs per update,
``OnlineLoop.update()`` (a replay sample, a world-model update, then a behaviour update in
imagination on that batch's posterior states), on Meta-World's shapes (the ``wm3c`` split's
family: 2 language components, 18 train tasks, 4-dim actions; ``state`` is the 39-dim vector with
the MLP encoder, ``pixels`` 64x64x3 uint8 frames with the CNN) and a replay of random episodes of
251 steps. Variants:
  wm3c       the agent as trained (factorized, masks, MINE)
  wm3c-nomi  the same without the MI estimators (for attribution)
  dreamerv3  factorized=false, masks=false, mutual_information=false: one latent of the same
             total size, no tokens or task embedding, the full state to the actor and critic
  wm3c-blockdiag  wm3c with every grouped layer as one block-diagonal matmul (the layout before
             ``networks.BATCHED_MIN``), so that the layout's gain is measured in the same run
  wm3c-mae   WM3C MAE (pixels only): the preset's ``-mae`` twin (``small`` -> ``small-mae``), the
             masked autoencoder's own update included; its ratio to wm3c (the CNN) is reported too
The variants' updates are interleaved (wm3c, wm3c-nomi, dreamerv3, wm3c, ...) so that a change in
the machine's load hits all alike; min and median seconds per update are reported. Target: wm3c
at most 1.2x dreamerv3's time per update.

    python benchmarks/train_throughput.py [--seconds 10] [--presets tiny small] [--threads 1] [--json out.json]
    python benchmarks/train_throughput.py --agent [--agent-preset small] [--obs state pixels] [--repeats 5]
        [--variants wm3c dreamerv3] [--compile off|on|both] [--precision float32|bf16]
    python benchmarks/train_throughput.py --agent --agent-preset small --obs pixels --variants wm3c wm3c-mae
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import time
from types import SimpleNamespace
from unittest import mock

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F

from agents.wm3c import WorldModel, load_wm3c_config, networks
from agents.wm3c.compiled import setup_compile
from agents.wm3c.loop import OnlineLoop, build_agent_parts
from agents.wm3c.replay import Episode, EpisodeReplay

VARIANTS = {
    "factorized": {},
    "factorized-nomi": {"mutual_information": False},
    "unfactorized": {"factorized": False},
}


def rate(preset: str, overrides: dict, seconds: float, device: str) -> tuple[float, int]:
    """Updates/s of one configuration (after 3 warm-up updates) and its parameter count."""
    extra = {"encoder": "mlp"} if preset == "tiny" else {}
    cfg = load_wm3c_config(preset, {**extra, **overrides, "device": device})
    shape = (6,) if cfg.model.encoder == "mlp" else (cfg.model.image_size, cfg.model.image_size, 3)
    torch.manual_seed(0)
    model = WorldModel(cfg, shape, 4, 18, [3, 3, 3]).to(device)
    opts = model.make_optimizers()
    b, t = cfg.optim.batch_size, cfg.optim.batch_length
    obs = (
        torch.randn(b, t, *shape)
        if cfg.model.encoder == "mlp"
        else torch.randint(0, 256, (b, t, *shape), dtype=torch.uint8)
    )
    is_first = torch.zeros(b, t)
    is_first[:, 0] = 1
    batch = {
        "obs": obs,
        "prev_action": F.one_hot(torch.randint(0, 4, (b, t)), 4).float(),
        "reward": torch.randn(b, t),
        "cont": torch.ones(b, t),
        "is_first": is_first,
        "task": torch.randint(0, 18, (b,)),
        "tokens": torch.randint(0, 3, (b, 3)),
    }
    batch = {k: v.to(device) for k, v in batch.items()}
    model.step.fill_(
        max(cfg.mine.mine_maximize_after, cfg.mine.mine_minimize_after, cfg.sparsity.sparsity_warmup // 2) + 1
    )
    for _ in range(3):
        model.update(batch, opts)
    if device != "cpu":
        torch.cuda.synchronize()
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        model.update(batch, opts)
        n += 1
    if device != "cpu":
        torch.cuda.synchronize()
    return n / (time.perf_counter() - start), sum(p.numel() for p in model.parameters())


AGENT_VARIANTS = {
    "wm3c": {},
    "wm3c-nomi": {"mutual_information": False},
    "dreamerv3": {"factorized": False, "masks": False, "mutual_information": False},
    "wm3c-blockdiag": {},
    "wm3c-mae": {"encoder": "mae"},
}
#: variants that differ only in the grouped layers' layout: networks.BATCHED_MIN during their updates
LAYOUT_VARIANTS = {"wm3c-blockdiag": math.inf}
#: Meta-World through CompMW: the wm3c split's 18 train tasks, language components of 20 and 22 tokens
MW_TASKS, MW_NVEC, MW_ACTION_DIM, MW_STATE_DIM, MW_EPISODE = 18, [20, 22], 4, 39, 251


def agent_loop(preset: str, obs: str, overrides: dict, device: str, extra: dict | None = None):
    """An :class:`OnlineLoop` over a replay of random Meta-World-shaped episodes (no env: only ``update``)."""
    if overrides.get("encoder") == "mae":  # the preset's MAE twin, at its own image size
        if obs != "pixels":
            raise ValueError("the wm3c-mae variant reads pixels: run it with --obs pixels")
        rest = {k: v for k, v in overrides.items() if k != "encoder"}
        cfg = load_wm3c_config(f"{preset}-mae", {**(extra or {}), **rest, "device": device})
    else:
        encoder = {"encoder": "mlp"} if obs == "state" else {"encoder": "cnn", "image_size": 64}
        cfg = load_wm3c_config(preset, {**encoder, **(extra or {}), **overrides, "device": device})
    if obs == "state":
        space = gym.spaces.Box(-np.inf, np.inf, (MW_STATE_DIM,), np.float64)
    else:
        space = gym.spaces.Box(0, 255, (cfg.model.image_size, cfg.model.image_size, 3), np.uint8)
    action_space = gym.spaces.Box(-1.0, 1.0, (MW_ACTION_DIM,), np.float32)
    torch.manual_seed(0)
    model, behavior = build_agent_parts(cfg, space, action_space, MW_TASKS, "metaworld")
    rng = np.random.default_rng(0)
    replay = EpisodeReplay(10**9)
    for task in range(MW_TASKS):  # two episodes per task
        for _ in range(2):
            if obs == "state":
                o = rng.standard_normal((MW_EPISODE, MW_STATE_DIM)).astype(np.float32)
            else:
                o = rng.integers(0, 256, (MW_EPISODE, *space.shape), dtype=np.uint8)
            act = rng.uniform(-1, 1, (MW_EPISODE, MW_ACTION_DIM)).astype(np.float32)
            act[0] = 0
            cont = np.ones(MW_EPISODE, np.uint8)
            tokens = np.array([task % MW_NVEC[0], task % MW_NVEC[1]], np.int64)
            replay.add(Episode(o, act, rng.random(MW_EPISODE).astype(np.float32), cont, task, tokens), write=False)
    loop = OnlineLoop(
        cfg,
        model,
        behavior,
        replay,
        SimpleNamespace(num_envs=1),
        task_ids=[0],
        tokens=np.zeros((1, 2), np.int64),
        seed=0,
        prefill=0,
    )
    # every loss term active: past the MI and mask switches
    model.step.fill_(
        max(cfg.mine.mine_maximize_after, cfg.mine.mine_minimize_after, cfg.sparsity.sparsity_warmup // 2) + 1
    )
    params = sum(p.numel() for p in model.parameters()) + sum(p.numel() for p in behavior.parameters())
    return loop, params


def agent_rows(
    preset: str,
    obs: str,
    repeats: int,
    device: str,
    batch: tuple[int, int] | None,
    *,
    variants: list[str] | None = None,
    compile_modes: tuple[bool, ...] = (False,),
    precision: str = "float32",
) -> list[dict]:
    """Seconds per ``OnlineLoop.update()`` of each variant, the variants interleaved ``repeats`` times.

    Both wall-clock and CPU seconds (``time.process_time``, all threads of this process) are kept:
    on a machine shared with other jobs the CPU time is what the update itself costs, the wall time
    mostly what the scheduler gave it (on CUDA only the wall time means anything).
    ``compile_modes``: eager (False) and/or compiled (True, ``--compile on``) copies of each variant;
    a compiled copy is named ``VARIANT+compiled``, its first (warm-up) update's wall time is its
    compile time, and its ratios are against the compiled dreamerv3 and its own eager copy.
    """
    extra = {"batch_size": batch[0], "batch_length": batch[1]} if batch else {}
    names = variants or [n for n in AGENT_VARIANTS if n != "wm3c-mae" or obs == "pixels"]
    if "dreamerv3" not in names:
        names = [*names, "dreamerv3"]
    loops = {}
    for on in compile_modes:
        for name in names:
            key = f"{name}+compiled" if on else name
            loops[key] = agent_loop(preset, obs, AGENT_VARIANTS[name], device, extra)
            loops[key][0].precision = precision
            if on:
                setup_compile("on", device, [loops[key][0].model, loops[key][0].behavior])

    def one(loop, name: str) -> tuple[float, float]:
        if device != "cpu":
            torch.cuda.synchronize()
        layout = LAYOUT_VARIANTS.get(name.removesuffix("+compiled"), networks.BATCHED_MIN)
        wall, cpu = time.perf_counter(), time.process_time()
        with mock.patch.object(networks, "BATCHED_MIN", layout):
            loop.update()
        if device != "cpu":
            torch.cuda.synchronize()
        return time.perf_counter() - wall, time.process_time() - cpu

    warmup = {name: one(loop, name)[0] for name, (loop, _) in loops.items()}  # compiles the compiled copies
    times: dict[str, dict[str, list[float]]] = {name: {"wall": [], "cpu": []} for name in loops}
    for _ in range(repeats):
        for name, (loop, _) in loops.items():
            wall, cpu = one(loop, name)
            times[name]["wall"].append(wall)
            times[name]["cpu"].append(cpu)
    cfg = next(iter(loops.values()))[0].cfg
    rows = []
    for name, (_, params) in loops.items():
        on = name.endswith("+compiled")
        ref = "dreamerv3+compiled" if on else "dreamerv3"
        base = {k: (min(v), statistics.median(v)) for k, v in times[ref].items()}
        row = {
            "preset": preset,
            "obs": obs,
            "batch": f"{cfg.optim.batch_size}x{cfg.optim.batch_length}",
            "variant": name,
            "compiled": on,
            "precision": precision,
            "warmup_wall_s": warmup[name],
        }
        eager = name.removesuffix("+compiled")
        for kind, values in times[name].items():
            low, med = min(values), statistics.median(values)
            row[f"{kind}_s_min"], row[f"{kind}_s_median"] = low, med
            row[f"{kind}_ratio_min"], row[f"{kind}_ratio_median"] = low / base[kind][0], med / base[kind][1]
            row[f"{kind}_s"] = values
            if on and eager in times:  # the compiled copy's speed-up over its eager copy, median over median
                row[f"{kind}_speedup_median"] = statistics.median(times[eager][kind]) / med
            cnn = "wm3c+compiled" if on else "wm3c"
            if cnn in times:  # against WM3C CNN (the wm3c-mae rows' comparison), median over median
                row[f"{kind}_vs_wm3c_median"] = med / statistics.median(times[cnn][kind])
        row["params"] = params
        rows.append(row)
    return rows


def main_agent(args: argparse.Namespace, results: dict) -> None:
    batch = tuple(int(x) for x in args.agent_batch.split("x")) if args.agent_batch else None
    modes = {"off": (False,), "on": (True,), "both": (False, True)}[args.compile]
    print(
        "| preset | obs | batch | variant | CPU s/update min / median | wall s/update min / median | params "
        "| CPU time vs dreamerv3 (min / median) | wall time vs dreamerv3 (min / median) "
        "| compiled speed-up (CPU / wall, medians) | CPU / wall time vs wm3c (medians) | warm-up (compile) wall s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for obs in args.obs:
        for r in agent_rows(
            args.agent_preset,
            obs,
            args.repeats,
            args.device,
            batch,
            variants=args.variants,
            compile_modes=modes,
            precision=args.precision,
        ):
            speedup = (
                f"{r['cpu_speedup_median']:.2f}x / {r['wall_speedup_median']:.2f}x" if "cpu_speedup_median" in r else ""
            )
            vs_cnn = (
                f"{r['cpu_vs_wm3c_median']:.2f}x / {r['wall_vs_wm3c_median']:.2f}x" if "cpu_vs_wm3c_median" in r else ""
            )
            print(
                f"| {r['preset']} | {r['obs']} | {r['batch']} | {r['variant']} "
                f"| {r['cpu_s_min']:.3f} / {r['cpu_s_median']:.3f} | {r['wall_s_min']:.3f} / {r['wall_s_median']:.3f} "
                f"| {r['params']:,} | {r['cpu_ratio_min']:.2f}x / {r['cpu_ratio_median']:.2f}x "
                f"| {r['wall_ratio_min']:.2f}x / {r['wall_ratio_median']:.2f}x | {speedup} | {vs_cnn} "
                f"| {r['warmup_wall_s']:.1f} |",
                flush=True,
            )
            results["rows"].append(r)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--presets", nargs="+", default=["tiny", "small"])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--json", default=None)
    parser.add_argument("--agent", action="store_true", help="full-agent rows (OnlineLoop.update) instead")
    parser.add_argument("--agent-preset", default="small", help="preset of the full-agent rows (default small)")
    parser.add_argument("--agent-batch", default=None, help="BxT batch override of the full-agent rows, e.g. 16x32")
    parser.add_argument("--obs", nargs="+", default=["state", "pixels"], choices=("state", "pixels"))
    parser.add_argument("--repeats", type=int, default=5, help="interleaved updates per variant (full agent)")
    parser.add_argument(
        "--variants", nargs="+", default=None, choices=list(AGENT_VARIANTS), help="full-agent variants (default all)"
    )
    parser.add_argument(
        "--precision", default="float32", choices=("float32", "bf16"), help="full agent: the update's arithmetic"
    )
    parser.add_argument(
        "--compile",
        default="off",
        choices=("off", "on", "both"),
        help="full agent: eager, compiled (torch.compile), or both side by side (default off)",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    results = {
        "machine": f"{platform.processor() or platform.machine()}, torch {torch.__version__}",
        "threads": args.threads,
        "device": args.device,
        "load_average_start": os.getloadavg(),
        "rows": [],
    }
    if args.agent:
        main_agent(args, results)
        results["load_average_end"] = os.getloadavg()
        print(
            f"load average (1 min) at start {results['load_average_start'][0]:.1f}, at end "
            f"{results['load_average_end'][0]:.1f}"
        )
        if args.json:
            with open(args.json, "w") as f:
                json.dump(results, f, indent=2)
        return
    print("| preset | variant | updates/s | s/update | params | time vs unfactorized |")
    print("|---|---|---|---|---|---|")
    for preset in args.presets:
        rows = {name: rate(preset, ov, args.seconds, args.device) for name, ov in VARIANTS.items()}
        base = rows["unfactorized"][0]
        for name, (ups, params) in rows.items():
            ratio = base / ups
            print(f"| {preset} | {name} | {ups:.2f} | {1 / ups:.3f} | {params:,} | {ratio:.2f}x |")
            results["rows"].append(
                {
                    "preset": preset,
                    "variant": name,
                    "updates_per_s": ups,
                    "params": params,
                    "time_ratio_vs_unfactorized": ratio,
                }
            )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
