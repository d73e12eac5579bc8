#!/usr/bin/env bash
# Idempotent setup: Debian's Mesa packages for headless rendering (when missing and root), then a
# virtual environment at .venv with compenv and its test tools, at the versions of
# requirements/lock-cpu.txt (refreshed by `make lock`). Re-running does only what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
LOCK=requirements/lock-cpu.txt   # pins what is installed (pip -c); pyproject.toml keeps the lower bounds
DEBS="libegl1 libgl1-mesa-dri libosmesa6"

missing=""
for pkg in $DEBS; do
    dpkg -s "$pkg" >/dev/null 2>&1 || missing="$missing $pkg"
done
if [ -n "$missing" ]; then
    if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
        echo "setup: installing Debian packages:$missing"
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $missing >/dev/null
    else
        echo "setup: warning: missing Debian packages:$missing (pixel observations need them;" \
             "run as root: apt-get install$missing)" >&2
    fi
fi

if [ ! -x .venv/bin/python ]; then
    echo "setup: creating .venv"
    "$PYTHON" -m venv .venv
fi

# the lock holds one Python version's wheels: another Python installs without it, and says so
LOCK_PY=$(sed -n 's/.*with Python \([0-9]*\.[0-9]*\).*/\1/p' "$LOCK" | head -n 1)
VENV_PY=$(.venv/bin/python -c 'import sys; print("%d.%d" % sys.version_info[:2])')
CONSTRAINTS=(-c "$LOCK")
if [ "$LOCK_PY" != "$VENV_PY" ]; then
    echo "setup: warning: $LOCK pins the versions for Python $LOCK_PY, this is Python $VENV_PY:" \
         "installing the newest versions pyproject.toml allows (scripts/lock.sh makes a lock for it)" >&2
    CONSTRAINTS=()
fi

stamp=.venv/.compenv-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ scripts/setup.sh -nt "$stamp" ] || [ "$LOCK" -nt "$stamp" ]; then
    echo "setup: installing compenv into .venv"
    .venv/bin/python -m pip install -q --upgrade pip
    if ! .venv/bin/python -c "import torch" 2>/dev/null; then
        if command -v nvidia-smi >/dev/null && nvidia-smi >/dev/null 2>&1; then
            echo "setup: NVIDIA GPU found: torch comes with its CUDA build"
        else
            # without a GPU, a bare `torch` requirement would pull a multi-GB CUDA build
            echo "setup: no NVIDIA GPU: installing torch's CPU build"
            .venv/bin/python -m pip install -q --no-compile ${CONSTRAINTS[@]+"${CONSTRAINTS[@]}"} "torch==2.13.0"
        fi
    fi
    .venv/bin/python -m pip install -q --no-compile ${CONSTRAINTS[@]+"${CONSTRAINTS[@]}"} -e ".[test,agents,experiments,datasets]"
    # the bytecode pip would compile one file after another, on every core at once (-j 0); like pip,
    # it skips the few files that are not this Python's syntax (torch's tests of Python 3.12)
    echo "setup: compiling the installed packages' bytecode"
    .venv/bin/python -m compileall -qq -j 0 "$(.venv/bin/python -c 'import sysconfig; print(sysconfig.get_path("purelib"))')" || true
    touch "$stamp"
fi
