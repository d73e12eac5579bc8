#!/usr/bin/env bash
# Identification on CompSynth under the protocol of docs/results.md ("Tuning draws and held-out
# draws"): every variant x held-out process draw x seed, each a `wm3c identify` run with weight
# snapshots (the identification-over-training curve), JOBS at a time, one torch thread each; then
# one summary and one figure-3 PNG per draw and one over all draws.
#
#   scripts/identify_heldout.sh OUT [--set KEY=VALUE ...]      # extra settings go to every run
#
#   DRAWS     process draws (default "101 102 103": the held-out draws; tuning draws are 0, 2, 3)
#   SEEDS     training seeds (default "0 1 2")
#   VARIANTS  any of wm3c, dreamerv3, dreamerv3-tokens (default: all three)
#   JOBS      runs at a time (default 2, for this 2-core machine)
#   PRESET    the wm3c preset (default synthetic)
#
# A finished run (its identification.json exists) is skipped and a killed one resumes from its
# checkpoint, so rerunning the same line finishes an interrupted grid. Every draw is checked
# against assumption 5 of the paper's theorem 1 before any run starts.
set -euo pipefail

if [ $# -lt 1 ] || [ "${1#-}" != "$1" ]; then
    echo "usage: $0 OUT [--set KEY=VALUE ...]" >&2
    exit 2
fi
OUT=$1
shift
EXTRA=("$@")
DRAWS=${DRAWS:-"101 102 103"}
SEEDS=${SEEDS:-"0 1 2"}
VARIANTS=${VARIANTS:-"wm3c dreamerv3 dreamerv3-tokens"}
JOBS=${JOBS:-2}
PRESET=${PRESET:-synthetic}
ROOT=$(cd "$(dirname "$0")/.." && pwd)
PY=${PYTHON:-$ROOT/.venv/bin/python}
[ -x "$PY" ] || PY=python
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1

# the process settings of the extra arguments, for the assumption-5 check (e.g. cross_coupling)
PROCESS_CONFIG="{}"
for arg in "${EXTRA[@]}"; do
    case $arg in process_config=*) PROCESS_CONFIG=${arg#process_config=} ;; esac
done
"$PY" - "$PROCESS_CONFIG" $DRAWS <<'EOF'
import sys

import yaml

from compenv.synthetic import check_assumption5, get_process

config = yaml.safe_load(sys.argv[1]) or {}
for draw in map(int, sys.argv[2:]):
    result = check_assumption5(get_process(draw, config))
    print(f"process draw {draw}: {str(result).splitlines()[0]}")
    if not result.passed:
        sys.exit(f"process draw {draw} fails assumption 5: identification is not guaranteed there; pick another draw")
EOF

mkdir -p "$OUT/logs"
jobs_file=$OUT/jobs.txt
: >"$jobs_file"
for variant in $VARIANTS; do
    case $variant in
        wm3c) sets=() ;;
        dreamerv3) sets=(--set factorized=false) ;;
        dreamerv3-tokens) sets=(--set factorized=false --set baseline_tokens=true) ;;
        *) echo "unknown variant '$variant'; allowed: wm3c, dreamerv3, dreamerv3-tokens" >&2; exit 2 ;;
    esac
    for draw in $DRAWS; do
        for seed in $SEEDS; do
            run=$OUT/$variant-p$draw-s$seed
            [ -f "$run/identification.json" ] && continue
            resume=()
            [ -f "$run/checkpoint.pt" ] && resume=(--resume)
            printf '%q ' "$PY" -m agents.wm3c.cli identify --preset "$PRESET" --seed "$seed" \
                --set "process_seed=$draw" --set snapshot_every=250 "${sets[@]}" "${EXTRA[@]}" \
                --no-progress --out "$run" "${resume[@]}" >>"$jobs_file"
            printf '> %q 2>&1\n' "$OUT/logs/$variant-p$draw-s$seed.log" >>"$jobs_file"
        done
    done
done
echo "$(wc -l <"$jobs_file") runs to do, $JOBS at a time (logs: $OUT/logs/)"
# each line is one run; xargs keeps JOBS of them going
tr '\n' '\0' <"$jobs_file" | xargs -0 -r -P "$JOBS" -I{} bash -c '{} && echo "done: {}" | sed "s/ .*--out / /; s/ >.*//"'

# the summaries are the script's own, rewritten as the grid grows: --force replaces them
for draw in $DRAWS; do
    "$PY" -m agents.wm3c.cli summarize "$OUT"/*-p"$draw"-s* --out "$OUT/summary-p$draw.json" --force \
        --figure "$OUT/figure3-p$draw.png" >/dev/null
done
"$PY" -m agents.wm3c.cli summarize "$OUT"/*-p*-s* --out "$OUT/summary.json" --force
