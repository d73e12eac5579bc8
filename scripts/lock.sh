#!/usr/bin/env bash
# Refresh requirements/lock-cpu.txt, the versions that scripts/setup.sh and CI install: a fresh
# virtual environment gets what setup installs without the lock (torch's CPU build, then compenv
# with its test, agents and experiments extras: the newest versions pyproject.toml allows), and
# its `pip freeze` (compenv itself left out) becomes the lock. `make lock` runs it.
#
# Usage: scripts/lock.sh [--from VENV]   (--from: freeze an existing environment instead, e.g.
#        one that setup.sh has just made; nothing is installed then)
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
LOCK=requirements/lock-cpu.txt
TORCH="torch==2.13.0"   # keep in step with scripts/setup.sh

venv=""
if [ "${1:-}" = "--from" ]; then
    venv=${2:?"--from needs a virtual environment folder"}
    [ -x "$venv/bin/python" ] || { echo "lock: $venv is not a virtual environment (no bin/python)" >&2; exit 2; }
elif [ $# -gt 0 ]; then
    echo "lock: unknown argument '$1'; usage: scripts/lock.sh [--from VENV]" >&2
    exit 2
else
    venv=$(mktemp -d)/venv
    trap 'rm -rf "$(dirname "$venv")"' EXIT
    echo "lock: installing into a fresh environment ($venv)"
    "$PYTHON" -m venv "$venv"
    "$venv/bin/python" -m pip install -q --upgrade pip
    "$venv/bin/python" -m pip install -q "$TORCH"
    "$venv/bin/python" -m pip install -q -e ".[test,agents,experiments,datasets]"
fi

tmp=$(mktemp "$LOCK.XXXXXX")
{
    echo "# The versions scripts/setup.sh and CI install (pip install -c $LOCK); lower bounds stay in"
    echo "# pyproject.toml. Made by scripts/lock.sh (make lock) with $("$venv/bin/python" -V) on $(uname -m)."
    echo "# Local version labels (+cpu) are dropped: ==X matches the CPU and the CUDA builds of X."
    "$venv/bin/python" -m pip freeze --exclude-editable --all | grep -v -i -E '^(pip|setuptools|wheel|compenv)==' \
        | sed -E 's/\+[A-Za-z0-9.]+$//'
} >"$tmp"
chmod 644 "$tmp"
mv "$tmp" "$LOCK"
echo "lock: wrote $LOCK ($(grep -vc '^#' "$LOCK") packages)"
