"""Offline WM3C CNN (`small`) and WM3C MAE (`small-mae`) on the same collected Meta-World pixel episodes,
each trained for the same wall-clock budget (`wm3c pretrain`'s runs, read by scripts/compare_encoders.py).

    python scripts/offline_encoders.py OUT SECONDS EPISODES LENGTH
"""

import io
import json
import signal
import sys
import time

import numpy as np
import torch

import compenv
from agents.wm3c.config import load_wm3c_config, resolve_encoder
from agents.wm3c.fit import RESUMABLE_KEYS, create_run, fit
from agents.wm3c.pretrain import collect, env_facts, model_for, to_sequences
from compenv.io import atomic_write_bytes, atomic_write_text

torch.set_num_threads(1)
out, budget = sys.argv[1], float(sys.argv[2])
episodes, length = int(sys.argv[3]), int(sys.argv[4])
sp = compenv.load_split("wm3c")
t0 = time.time()
data = collect(sp.tasks("train"), episodes, length, 64, 0, progress=False)
print(f"collected {episodes} x {length} in {time.time() - t0:.0f} s", flush=True)
buf = io.BytesIO()
np.savez_compressed(buf, **data)


class Budget(Exception):
    pass


def stop(*_):
    raise Budget()


signal.signal(signal.SIGALRM, stop)
for label, preset in (("cnn", "small"), ("mae", "small-mae")):
    cfg = load_wm3c_config(
        preset,
        [
            "seed=0",
            f"episodes={episodes}",
            f"episode_length={length}",
            "steps=100000",
            "checkpoint_every=5",
            "log_every=5",
        ],
    )
    cfg = resolve_encoder(cfg, (64, 64, 3))  # as pretrain writes it: the resolved encoder
    torch.manual_seed(0)
    run = create_run(f"{out}/{label}-s0", cfg, False, RESUMABLE_KEYS)
    atomic_write_bytes(run.path / "episodes.npz", buf.getvalue())
    model, index = model_for(cfg, sp)
    meta = {"split": sp.name, "task_index": index, "action_repeat": env_facts(sp.train[0])["action_repeat"]}
    atomic_write_text(run.path / "split.json", json.dumps(meta) + "\n")
    start, cpu = time.time(), time.process_time()
    signal.alarm(int(budget))
    try:
        fit(model, to_sequences(data, index), cfg, run, progress=False)
    except Budget:
        pass
    signal.alarm(0)
    print(
        f"{label}: {int(model.step)} updates in {time.time() - start:.0f} s wall, "
        f"{time.process_time() - cpu:.0f} s CPU",
        flush=True,
    )
