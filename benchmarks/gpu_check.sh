#!/usr/bin/env bash
# The day a GPU is lent: is `paper` fast enough on one GPU? (issue 15, "Speed")
#
# Target: 5M env steps in at most 2 days on one H100, i.e. >= 29 env steps/s of `wm3c train
# --preset paper` (64x64 pixels, batch 50 x 50, train ratio 500: 0.2 updates per env step) on the
# wm3c split's 18 train tasks. Steps, a few minutes in all:
#   1. setup: GL loaders from .gl/ (if carried), the wheels of .whl/ into /tmp/site
#      (benchmarks/gpu_wheels.sh makes both), MUJOCO_GL=egl
#   2. checks: the GPU (nvidia-smi, torch), the packages, one rendered CompMW env (steps/s)
#   3. the full-agent update, side by side (benchmarks/train_throughput.py --agent --compile both):
#      wm3c vs dreamerv3 at `paper` on pixels, eager and compiled (torch.compile), at --precision
#      (default bf16 autocast): seconds per update, wm3c/dreamerv3 (target <= 1.2x) and the
#      compiled speed-up
#   4. `wm3c train --preset paper --device cuda` on the 18 train tasks with prefill 0, stopped at a
#      time limit (benchmarks/online_throughput.py), eager and compiled (--compile off on; add
#      cudagraphs for CUDA graphs), with
#      --precision (default bf16): env steps/s once updates run, from metrics.jsonl; the compile
#      time apart
#   5. the verdict: the faster run's train env steps/s >= 29 or not, and the days 5M env steps would take
#
# WM3C MAE (--encoder mae, a device call of its own): step 3 is wm3c-mae (`paper-mae`) beside wm3c
# (CNN) and dreamerv3, step 4 and the verdict `wm3c train --preset paper-mae`.
#
# On the GPU machine (device tool; carry [".whl", ".gl"]), results also under $OUT:
#   bash benchmarks/gpu_check.sh [--steps N] [--time-limit S] [--mode sync|async] [--tasks all|a,b]
#       [--precision bf16|float32] [--compile "off on cudagraphs"] [--encoder cnn|mae]   (default "off on", cnn)
# Here, on the CPU (checks the wheels install for Python 3.12 and runs steps 2-5 at `tiny`):
#   bash benchmarks/gpu_check.sh --dry-run
set -uo pipefail
cd "$(dirname "$0")/.."

# one device call is at most 10 minutes: two runs of 200 s in step 4 (compile included) by default;
# --compile "off on cudagraphs" adds the CUDA-graph run (a third 200 s)
DRY=0 STEPS=7200 LIMIT=200 MODE=sync TASKS=all REPEATS=5 LOG=360 SIZE=64 PRECISION=bf16 COMPILE="off on" ENCODER=cnn
while [ $# -gt 0 ]; do
    case "$1" in
        --dry-run) DRY=1 ;;
        --steps) STEPS=$2; shift ;;
        --time-limit) LIMIT=$2; shift ;;
        --mode) MODE=$2; shift ;;
        --tasks) TASKS=$2; shift ;;
        --repeats) REPEATS=$2; shift ;;
        --precision) PRECISION=$2; shift ;;
        --compile) COMPILE=$2; shift ;;
        --encoder) ENCODER=$2; shift ;;
        *) echo "unknown argument $1" >&2; exit 2 ;;
    esac
    shift
done
case "$ENCODER" in cnn|mae) ;; *) echo "--encoder must be cnn or mae, got $ENCODER" >&2; exit 2 ;; esac
OUTDIR=${OUT:-/tmp/gpu_check_out}
mkdir -p "$OUTDIR"
export PYTHONUNBUFFERED=1
echo "== gpu_check $(date -u +%FT%TZ) on $(hostname), $(nproc) CPUs; dry run: $DRY"

# ---------------------------------------------------------------- 1. setup
if [ "$DRY" = 1 ]; then
    PY=${PYTHON:-.venv/bin/python}
    [ -x "$PY" ] || PY=python3
    COMPILE="off on"  # no CUDA graphs on a CPU
    PRESET=tiny DEVICE=cpu OBS_AGENT=state TASKS=button-press,door-close STEPS=560 LIMIT=3000 REPEATS=2 LOG=20 SIZE=16
    if ls .whl/*.whl >/dev/null 2>&1; then   # the install step, for the GPU's Python 3.12
        rm -rf /tmp/site-dry
        "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site-dry \
            --python-version 3.12 --implementation cp --only-binary=:all: \
            --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
            .whl/*.whl && echo "wheels install for cp312: $(ls /tmp/site-dry | grep -c dist-info) distributions" \
            || { echo "FAIL: the wheels of .whl/ do not install for Python 3.12"; exit 1; }
    else
        echo "no .whl/ here (bash benchmarks/gpu_wheels.sh makes it): install step not checked"
    fi
    export MUJOCO_GL=${MUJOCO_GL:-egl}   # no backend probe (a probe can time out on a loaded machine)
else
    PY=python3
    PRESET=paper DEVICE=cuda OBS_AGENT=pixels
    if ls .gl/*.deb >/dev/null 2>&1; then
        for f in .gl/*.deb; do dpkg -x "$f" /; done
        ldconfig
    fi
    if ls .whl/*.whl >/dev/null 2>&1; then
        "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site \
            .whl/*.whl || { echo "FAIL: pip install of .whl/"; exit 1; }
        export PYTHONPATH=/tmp/site
    else
        echo "no .whl/ carried: gymnasium, metaworld and mujoco must already be installed"
    fi
    export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl
    vendor=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
    [ -f "$vendor" ] && export __EGL_VENDOR_LIBRARY_FILENAMES=$vendor
fi
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
# the variants of step 3 and the preset of step 4: WM3C CNN, or WM3C MAE (pixels; `PRESET-mae`)
VARIANTS="wm3c dreamerv3" TRAIN_PRESET=$PRESET
if [ "$ENCODER" = mae ]; then
    VARIANTS="wm3c-mae wm3c dreamerv3" TRAIN_PRESET=$PRESET-mae OBS_AGENT=pixels
fi

# ---------------------------------------------------------------- 2. checks
if [ "$DRY" = 0 ]; then
    nvidia-smi -L || { echo "FAIL: nvidia-smi"; exit 1; }
fi
"$PY" - "$DEVICE" "$SIZE" <<'EOF' || { echo "FAIL: environment check"; exit 1; }
import sys, time
import torch
device = sys.argv[1]
print(f"python {sys.version.split()[0]}, torch {torch.__version__}, cuda available {torch.cuda.is_available()}")
if device == "cuda":
    assert torch.cuda.is_available(), "torch sees no GPU"
    print("gpu:", torch.cuda.get_device_name(0))
import importlib.metadata
import gymnasium, metaworld, mujoco
import compenv
versions = {name: importlib.metadata.version(name) for name in ("gymnasium", "metaworld", "mujoco")}
print(", ".join(f"{k} {v}" for k, v in versions.items()), f"MUJOCO_GL={__import__('os').environ.get('MUJOCO_GL')}")
size = int(sys.argv[2])
env = gymnasium.make(compenv.get_task("button-press").env_id, size=size)
obs, _ = env.reset(seed=0)
assert obs.shape == (size, size, 3) and obs.dtype.name == "uint8", (obs.shape, obs.dtype)
start, n = time.perf_counter(), 200
for _ in range(n):
    obs, *_ = env.step(env.action_space.sample())
print(f"one CompMW env, {size}x{size} pixels: {n / (time.perf_counter() - start):.1f} agent steps/s; frame mean {obs.mean():.1f}")
env.close()
EOF

# ---------------------------------------------------------------- 3. full-agent update, side by side
PRECISIONS=$PRECISION
[ "$DRY" = 1 ] && PRECISIONS=float32   # bf16 autocast on a CPU: slow, and step 4 checks it
for prec in $PRECISIONS; do
    echo "== full-agent update ($PRESET, $OBS_AGENT, $DEVICE, $prec): $VARIANTS, eager and compiled"
    # shellcheck disable=SC2086  # VARIANTS is a list of variants
    "$PY" benchmarks/train_throughput.py --agent --agent-preset "$PRESET" --obs "$OBS_AGENT" --repeats "$REPEATS" \
        --variants $VARIANTS --compile both --precision "$prec" --device "$DEVICE" \
        --json "$OUTDIR/agent_update_${ENCODER}_$prec.json" || echo "FAIL: the full-agent update benchmark ($prec)"
done

# ---------------------------------------------------------------- 4. wm3c train at the train ratio
echo "== wm3c train --preset $TRAIN_PRESET --device $DEVICE --precision $PRECISION --compile {$COMPILE}, ${SIZE}x$SIZE pixels, tasks $TASKS, $STEPS env steps or $LIMIT s, prefill 0"
# shellcheck disable=SC2086  # COMPILE is a list of --compile values
"$PY" benchmarks/online_throughput.py --preset "$TRAIN_PRESET" --obs pixels --size "$SIZE" --tasks "$TASKS" --steps "$STEPS" \
    --device "$DEVICE" --mode "$MODE" --time-limit "$LIMIT" --log-every "$LOG" --set prefill=0 \
    --compile $COMPILE --precision "$PRECISION" \
    --out "$OUTDIR/runs" --json "$OUTDIR/online_$ENCODER.json" || { echo "FAIL: wm3c train"; exit 1; }
rm -rf "$OUTDIR/runs"/*/replay "$OUTDIR/runs"/*/checkpoint.pt   # keep logs and metrics only

# ---------------------------------------------------------------- 5. verdict
"$PY" - "$OUTDIR/online_$ENCODER.json" "$TRAIN_PRESET" <<'EOF'
import json, sys
rows = json.load(open(sys.argv[1]))["rows"]
for r in [r for r in rows if "error" in r]:
    print(f"--compile {r['compile']} FAILED: {r['error'][-500:]}")
rows = [r for r in rows if "error" not in r]
for r in rows:
    print(f"--compile {r['compile']} (compiled: {r['compiled']}, compile s {r.get('compile_s')}): env steps "
          f"{r['env_steps']}, updates {r['updates']}, updates per env step {r.get('updates_per_env_step', float('nan')):.3f}, "
          f"train env steps/s {r.get('train_env_steps_per_s', float('nan')):.2f}, stopped at the time limit: {r['stopped_at_time_limit']}")
row = max(rows, key=lambda r: r.get("train_env_steps_per_s") or 0.0)
speed = row.get("train_env_steps_per_s")
if speed is None:
    print("no speed once updates ran: run longer (--steps, --time-limit); the first update comes after the first "
          "episodes end (250 agent steps of every task)")
    sys.exit(1)
days = 5e6 / speed / 86400
verdict = "MET" if speed >= 29 else "MISSED"
what = "" if sys.argv[2] in ("paper", "paper-mae") else f" (preset {sys.argv[2]}: a dry run, not the target's configuration)"
print(f"fastest (--compile {row['compile']}): train env steps/s {speed:.2f}, updates/s {row['train_updates_per_s']:.3f}: 5M env steps in {days:.2f} days; "
      f"target >= 29 env steps/s (5M in 2 days): {verdict}{what}")
EOF
