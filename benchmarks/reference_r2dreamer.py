"""Our full-agent update against a public reference: NM512/r2dreamer's DreamerV3 update, side by side.

Rows, all timed in this one process, their updates interleaved (ours, ours, theirs, theirs, ours, ...)
so that a change in the machine's load hits every row alike:

  wm3c             our agent as ``wm3c train`` runs it (``OnlineLoop.update()``: a replay sample, a
                   world-model update with its MINE step, a behaviour update in imagination), the
                   setup of ``train_throughput.py --agent`` (Meta-World shapes: 39-float state, 4-dim
                   actions, 18 tasks, 2 language components; random 251-step episodes; every loss on)
  dreamerv3        the same with ``factorized=false, masks=false, mutual_information=false``: one
                   latent of the same total size (our DreamerV3-like baseline)
  r2dreamer        r2dreamer's ``Dreamer.update(replay)`` with ``model.rep_loss=dreamer`` (its DreamerV3:
                   decoder, KL, reward and continue heads, actor-critic in imagination, the replay
                   value loss, one LaProp step with AGC), its RSSM as configured (GRU of 8 blocks,
                   1 hidden dynamics layer, 2 prior layers), every size set to our ``dreamerv3`` row's
  r2dreamer-dense  the same with the RSSM nearest to ours: ``rssm.blocks=1`` (a dense GRU),
                   ``dyn_layers=0``, ``img_layers=1``

The reference's sizes come from the built ``dreamerv3`` model and our config: deter (total),
stoch variables (total), classes, hidden, units, layers of the encoder, decoder, reward and continue
MLPs, actor and critic layers and units, batch size and length, imagination horizon, discount
(``model.horizon = 1 / (1 - discount)``) and entropy weight. Its data are random Meta-World-shaped
episodes in its own torchrl replay (18 x 2 episodes of 251 steps, as ours), so its update includes
its replay sample and the write-back of latents, as ours includes our replay sample. It runs in
float32 on the CPU: its ``autocast(float16)`` is replaced by a no-op (the module's ``autocast`` name,
from this script, not in its files), its ``GradScaler`` disables itself without CUDA, and
``model.compile=False`` (its ``torch.compile(mode="reduce-overhead")`` is made for CUDA graphs);
``--r2-autocast`` and ``--r2-compile`` put either back as shipped. The remaining differences are
listed in benchmarks/README.md.

Getting the reference (a scratch checkout and virtual env outside the repo; never commit its code):

    mkdir -p /tmp/r2dreamer
    git --git-dir=/work/.mirror/NM512+r2dreamer/repo archive HEAD | tar -x -C /tmp/r2dreamer
    python3.11 -m venv /tmp/r2venv
    /tmp/r2venv/bin/pip install torch==2.13.0 tensordict==0.15.7 torchrl==0.15.0 hydra-core==1.3.8 \\
        omegaconf==2.3.1 einops==0.8.2 ruamel.yaml==0.19.1 tensorboard==2.22.0

This script runs in our ``.venv``; ``--r2-site`` appends the env's site-packages to ``sys.path``
*after* ours (so torch, numpy and the rest stay ours; only tensordict, torchrl, hydra and omegaconf
come from there) and ``--r2dreamer`` puts the checkout first (its modules are top-level: ``dreamer``,
``rssm``, ``networks``, ...). Without ``--r2dreamer`` (or when the path is absent) the reference rows
are skipped with a message and only ours are timed.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/reference_r2dreamer.py --r2dreamer /tmp/r2dreamer \\
        --r2-site /tmp/r2venv/lib/python3.11/site-packages --presets state small --repeats 7 \\
        [--set imag_starts=0] [--json out.json]
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import json
import logging
import os
import platform
import statistics
import sys
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
import yaml

# the script's folder is on sys.path
from train_throughput import AGENT_VARIANTS, MW_ACTION_DIM, MW_EPISODE, MW_STATE_DIM, MW_TASKS, agent_loop

from compenv.io import atomic_write_text

OURS = ("wm3c", "dreamerv3")
#: the reference's RSSM variants: hydra overrides on top of its ``configs/model`` defaults
R2_STRUCTURES = {
    "r2dreamer": [],
    "r2dreamer-dense": ["model.rssm.blocks=1", "model.rssm.dyn_layers=0", "model.rssm.img_layers=1"],
}
#: the reference's modules (top-level names in its checkout)
R2_MODULES = ("dreamer", "rssm", "networks", "tools", "distributions", "optim", "buffer")


def cfg_value(cfg, name: str):
    """``cfg.name``, or ``cfg.<section>.name`` for a config grouped into sections (each key is unique)."""
    if hasattr(cfg, name):
        return getattr(cfg, name)
    for f in dataclasses.fields(cfg):
        section = getattr(cfg, f.name)
        if dataclasses.is_dataclass(section) and hasattr(section, name):
            return getattr(section, name)
    raise AttributeError(f"the WM3C config has no key {name!r}")


def loadavg() -> list[float]:
    with open("/proc/loadavg") as f:
        return [float(x) for x in f.read().split()[:3]]


def trainable(modules) -> int:
    seen, n = set(), 0
    for module in modules:
        for p in module.parameters():
            if p.requires_grad and id(p) not in seen:
                seen.add(id(p))
                n += p.numel()
    return n


# ---------------------------------------------------------------- ours


class Ours:
    def __init__(self, preset: str, variant: str, overrides: dict):
        self.loop, _ = agent_loop(preset, "state", AGENT_VARIANTS[variant], "cpu", overrides)
        self.params = trainable([self.loop.model, self.loop.behavior])

    def update(self) -> None:
        self.loop.update()

    def sizes(self) -> dict:
        """What the reference is given: our sizes, deter and stoch as the built model's totals."""
        cfg, model = self.loop.cfg, self.loop.model
        keys = "classes hidden units layers actor_layers actor_units batch_size batch_length horizon discount"
        out = {k: cfg_value(cfg, k) for k in keys.split()}
        out.update(
            deter=model.deter_dim,
            stoch=model.stoch_dim,
            actor_entropy=cfg_value(cfg, "actor_entropy"),
            imag_starts=cfg_value(cfg, "imag_starts"),
        )
        return out


# ---------------------------------------------------------------- the reference


def import_r2dreamer(path: Path, site: Path | None, keep_autocast: bool = False):
    """Its ``dreamer`` and ``buffer`` modules and hydra's ``compose``, from the checkout at ``path``."""
    clash = [m for m in R2_MODULES if m in sys.modules]
    if clash:
        raise RuntimeError(f"modules named like r2dreamer's are already imported: {clash}")
    if site is not None:
        if not site.is_dir():
            raise FileNotFoundError(f"--r2-site {site} is not a folder")
        sys.path.append(str(site))  # after ours: torch and numpy stay this venv's
    sys.path.insert(0, str(path))
    import buffer as r2_buffer
    import dreamer as r2_dreamer
    from hydra import compose, initialize_config_dir

    logging.getLogger("torchrl").setLevel(logging.WARNING)  # its storage's INFO line per replay

    if not keep_autocast:  # float32 on the CPU, as ours: its update wraps the loss in autocast(float16)
        r2_dreamer.autocast = lambda *args, **kwargs: contextlib.nullcontext()
    return r2_dreamer, r2_buffer, compose, initialize_config_dir


class Reference:
    def __init__(self, r2, sizes: dict, structure: str, seed: int = 0, compile: bool = False):
        r2_dreamer, r2_buffer, compose, initialize_config_dir = r2
        s = sizes
        n_steps = MW_TASKS * 2 * MW_EPISODE
        self.overrides = [
            "env=dmc_proprio",  # vector observations: its MLP encoder and decoder on every key ('.*')
            "device=cpu",
            f"model.compile={compile}",
            "model.rep_loss=dreamer",
            f"batch_size={s['batch_size']}",
            f"batch_length={s['batch_length']}",
            f"buffer.max_size={n_steps}",
            f"model.deter={s['deter']}",
            f"model.rssm.stoch={s['stoch']}",
            f"model.discrete={s['classes']}",
            f"model.hidden={s['hidden']}",
            f"model.units={s['units']}",
            f"model.encoder.mlp.layers={s['layers']}",
            f"model.decoder.mlp.layers={s['layers']}",
            f"model.reward.layers={s['layers']}",
            f"model.cont.layers={s['layers']}",
            f"model.actor.layers={s['actor_layers']}",
            f"model.actor.units={s['actor_units']}",
            f"model.critic.layers={s['actor_layers']}",
            f"model.critic.units={s['actor_units']}",
            f"model.imag_horizon={s['horizon']}",
            f"model.horizon={round(1 / (1 - s['discount']))}",
            f"model.act_entropy={s['actor_entropy']}",
            *R2_STRUCTURES[structure],
        ]
        configs = str(Path(r2_dreamer.__file__).parent / "configs")
        with initialize_config_dir(config_dir=configs, version_base=None):
            config = compose("configs", overrides=self.overrides)
        obs_space = gym.spaces.Dict({"state": gym.spaces.Box(-np.inf, np.inf, (MW_STATE_DIM,), np.float32)})
        act_space = gym.spaces.Box(-1.0, 1.0, (MW_ACTION_DIM,), np.float32)
        torch.manual_seed(seed)
        with contextlib.redirect_stdout(io.StringIO()) as printed:  # its per-module parameter counts
            self.agent = r2_dreamer.Dreamer(config.model, obs_space, act_space).to("cpu")
            self.replay = r2_buffer.Buffer(config.buffer)
            self._fill(config, seed)
        self.printed = printed.getvalue()
        self.params = sum(p.numel() for p in self.agent._named_params.values())

    def _fill(self, config, seed: int) -> None:
        """18 x 2 random episodes of 251 steps, as ``train_throughput.agent_loop``'s, one env per episode."""
        from tensordict import TensorDict

        gen = torch.Generator().manual_seed(seed)
        n = MW_TASKS * 2
        stoch, deter = int(config.model.rssm.stoch), int(config.model.deter)
        classes = int(config.model.rssm.discrete)
        for t in range(MW_EPISODE):
            flag = torch.full((n, 1), t == 0)
            step = TensorDict(
                {
                    "state": torch.randn(n, MW_STATE_DIM, generator=gen),
                    "action": torch.rand(n, MW_ACTION_DIM, generator=gen) * 2 - 1,
                    "reward": torch.rand(n, 1, generator=gen),
                    "is_first": flag,
                    "is_last": torch.full((n, 1), t == MW_EPISODE - 1),
                    "is_terminal": torch.zeros(n, 1, dtype=torch.bool),
                    "episode": torch.arange(n),
                    "stoch": torch.zeros(n, stoch, classes),
                    "deter": torch.zeros(n, deter),
                },
                batch_size=(n,),
            )
            self.replay.add_transition(step)

    def update(self) -> None:
        self.agent.update(self.replay)

    def sample(self) -> None:
        self.replay.sample()


# ---------------------------------------------------------------- timing


def timed(fn) -> tuple[float, float]:
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


def preset_rows(preset: str, args, r2, overrides: dict, results: dict) -> None:
    rows: dict[str, object] = {name: Ours(preset, name, overrides) for name in OURS}
    sizes = rows["dreamerv3"].sizes()
    results["sizes"][preset] = sizes
    if r2 is not None:
        for structure in args.structures:
            rows[structure] = Reference(r2, sizes, structure, args.seed, args.r2_compile)
            results["r2_overrides"][f"{preset}/{structure}"] = rows[structure].overrides
    for _ in range(args.warmup):
        for row in rows.values():
            row.update()
    times = {name: {"wall": [], "cpu": []} for name in rows}
    loads = [loadavg()]
    for _ in range(args.repeats):
        for name, row in rows.items():
            wall, cpu = timed(row.update)
            times[name]["wall"].append(wall)
            times[name]["cpu"].append(cpu)
        loads.append(loadavg())
    sample_cpu = []
    if r2 is not None:  # the reference's replay sample alone (part of its update)
        ref = rows[args.structures[0]]
        sample_cpu = [timed(ref.sample)[1] for _ in range(args.repeats)]
    base = {"ours": "dreamerv3", "ref": args.structures[0] if r2 is not None else None}
    for name, row in rows.items():
        out = {"preset": preset, "variant": name, "params": row.params, "loadavg": loads}
        for kind, values in times[name].items():
            out[f"{kind}_s"] = values
            out[f"{kind}_s_min"], out[f"{kind}_s_median"] = min(values), statistics.median(values)
        for other in base.values():
            if other is not None:
                out[f"cpu_vs_{other}"] = out["cpu_s_median"] / statistics.median(times[other]["cpu"])
                out[f"wall_vs_{other}"] = out["wall_s_median"] / statistics.median(times[other]["wall"])
        results["rows"].append(out)
        b = f"{sizes['batch_size']}x{sizes['batch_length']}"
        vs_ref = f"{out['cpu_vs_' + base['ref']]:.2f}x" if base["ref"] else "-"
        print(
            f"| {preset} | {b} | {name} | {row.params:,} | {out['cpu_s_min']:.3f} / {out['cpu_s_median']:.3f} "
            f"| {out['wall_s_min']:.2f} / {out['wall_s_median']:.2f} | {out['cpu_vs_dreamerv3']:.2f}x | {vs_ref} "
            f"| {out['wall_vs_dreamerv3']:.2f}x |",
            flush=True,
        )
    if sample_cpu:
        results["r2_sample_cpu_s"][preset] = sample_cpu
        print(
            f"| {preset} | | ({args.structures[0]}: its replay sample alone) | | "
            f"{min(sample_cpu):.3f} / {statistics.median(sample_cpu):.3f} | | | | |",
            flush=True,
        )
    print(f"load average during {preset}: " + ", ".join(f"{x[0]:.2f}" for x in loads), flush=True)


def parse_set(items: list[str]) -> dict:
    out = {}
    for item in items:
        if "=" not in item:
            raise SystemExit(f"--set expects key=value, got {item!r}")
        key, value = item.split("=", 1)
        out[key] = yaml.safe_load(value)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--r2dreamer", type=Path, default=None, help="r2dreamer checkout (skip its rows without)")
    parser.add_argument("--r2-site", type=Path, default=None, help="site-packages with tensordict, torchrl, hydra")
    parser.add_argument("--presets", nargs="+", default=["state", "small"], help="our presets, on the state vector")
    parser.add_argument("--structures", nargs="+", default=list(R2_STRUCTURES), choices=list(R2_STRUCTURES))
    parser.add_argument("--r2-compile", action="store_true", help="its torch.compile on (default off)")
    parser.add_argument("--r2-autocast", action="store_true", help="keep its autocast(float16) (default float32)")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="overrides of our rows")
    parser.add_argument("--repeats", type=int, default=7, help="timed updates per row, interleaved")
    parser.add_argument("--warmup", type=int, default=2, help="untimed updates per row first")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    overrides = parse_set(args.set)
    r2 = None
    if args.r2dreamer is None or not (args.r2dreamer / "dreamer.py").is_file():
        where = "no --r2dreamer given" if args.r2dreamer is None else f"no dreamer.py in {args.r2dreamer}"
        print(f"r2dreamer rows skipped: {where} (see this script's docstring for the scratch checkout)")
    else:
        warnings.filterwarnings("ignore", message=".*GradScaler is enabled, but CUDA is not available.*")
        warnings.filterwarnings("ignore", message=".*This overload of addcmul_ is deprecated.*")
        warnings.filterwarnings("ignore", message=".*To get the last learning rate computed by the scheduler.*")
        r2 = import_r2dreamer(args.r2dreamer.resolve(), args.r2_site, args.r2_autocast)
    results = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus, torch {torch.__version__}",
        "threads": args.threads,
        "our_overrides": overrides,
        "r2dreamer": str(args.r2dreamer) if r2 is not None else None,
        "r2_compile": args.r2_compile,
        "r2_autocast": args.r2_autocast,
        "loadavg_start": loadavg(),
        "sizes": {},
        "r2_overrides": {},
        "r2_sample_cpu_s": {},
        "rows": [],
    }
    if r2 is not None:
        import tensordict
        import torchrl

        results["r2_packages"] = {"tensordict": tensordict.__version__, "torchrl": torchrl.__version__}
    print(f"load average at start: {results['loadavg_start']}; torch threads {args.threads}; our overrides {overrides}")
    ref = args.structures[0] if r2 is not None else "reference"
    print(
        f"| preset | batch | variant | trainable params | CPU s/update min / median | wall s/update min / median "
        f"| CPU vs dreamerv3 (median) | CPU vs {ref} (median) | wall vs dreamerv3 (median) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for preset in args.presets:
        preset_rows(preset, args, r2, overrides, results)
    results["loadavg_end"] = loadavg()
    print(f"load average at end: {results['loadavg_end']}")
    if args.json:
        atomic_write_text(args.json, json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
