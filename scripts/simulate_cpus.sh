#!/usr/bin/env bash
# Run the known-answer and statistics tests under other BLAS and ATen kernels than this CPU picks,
# so that a machine other than this one is simulated (docs/suite.md, "Tests on other CPUs").
#
# What the libraries here honour (checked with threadpoolctl and torch.backends.cpu):
#   numpy, scipy: OpenBLAS (scipy-openblas, DYNAMIC_ARCH): OPENBLAS_CORETYPE picks the kernel set
#                 (Prescott: SSE3, Nehalem: SSE4, Sandybridge: AVX, Haswell/Zen: AVX2+FMA,
#                 SkylakeX: AVX-512; a set the CPU lacks dies of an illegal instruction: skipped).
#   torch (CPU):  ATen's vectorized kernels: ATEN_CPU_CAPABILITY=default|avx2|avx512;
#                 MKL's BLAS: MKL_CBWR=COMPATIBLE (MKL's portable code path), MKL_ENABLE_INSTRUCTIONS.
#
# Usage: scripts/simulate_cpus.sh [pytest args...]   (one pass at a time, one pytest worker)
# Environment: PASSES="name ..." to run some passes only; LOGS=DIR for one log per pass.
# Exit status: 0 when every pass that ran passed.
set -uo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-.venv/bin/python}
LOGS=${LOGS:-}
TESTS=(
    tests/compenv/eval/test_known_answers.py tests/compenv/eval/test_statistics.py tests/compenv/eval/test_report_statistics.py
    tests/compenv/envs/test_synthetic.py tests/compenv/eval/test_identification.py tests/compenv/eval/test_return_scored.py
    tests/agents/mtsac/test_sac_losses.py tests/agents/wm3c/test_world_model_losses.py
)

declare -A PASS_ENV=(
    [native]=""
    [openblas-prescott]="OPENBLAS_CORETYPE=Prescott"
    [openblas-nehalem]="OPENBLAS_CORETYPE=Nehalem"
    [openblas-sandybridge]="OPENBLAS_CORETYPE=Sandybridge"
    [openblas-haswell]="OPENBLAS_CORETYPE=Haswell"
    [openblas-zen]="OPENBLAS_CORETYPE=Zen"
    [openblas-skylakex]="OPENBLAS_CORETYPE=SkylakeX"
    [aten-default]="ATEN_CPU_CAPABILITY=default"
    [aten-avx2]="ATEN_CPU_CAPABILITY=avx2"
    [aten-avx512]="ATEN_CPU_CAPABILITY=avx512"
    [mkl-compatible]="MKL_CBWR=COMPATIBLE"
    [mkl-sse42]="MKL_ENABLE_INSTRUCTIONS=SSE4_2"
    [oldest]="OPENBLAS_CORETYPE=Prescott ATEN_CPU_CAPABILITY=default MKL_CBWR=COMPATIBLE"
)
ORDER="native openblas-prescott openblas-nehalem openblas-sandybridge openblas-haswell openblas-zen
openblas-skylakex aten-default aten-avx2 aten-avx512 mkl-compatible mkl-sse42 oldest"
PASSES=${PASSES:-$ORDER}

flags=$(grep -m1 '^flags' /proc/cpuinfo 2>/dev/null || true)
needs() {  # the CPU flag a pass's kernels need ("" when any x86-64 runs them)
    case "$1" in
        openblas-skylakex | aten-avx512) echo avx512f ;;
        openblas-haswell | openblas-zen | aten-avx2) echo avx2 ;;
        openblas-sandybridge) echo avx ;;
        openblas-nehalem) echo sse4_2 ;;
        *) echo "" ;;
    esac
}

"$PYTHON" - <<'EOF'
import numpy, threadpoolctl, torch
libs = ", ".join(f"{i['internal_api']} {i.get('version')} ({i.get('architecture')})" for i in threadpoolctl.threadpool_info() if i['user_api'] == 'blas')
print(f"simulate_cpus: numpy {numpy.__version__} on {libs}; torch {torch.__version__} "
      f"(BLAS {'mkl' if torch.backends.mkl.is_available() else 'other'}, ATen {torch.backends.cpu.get_cpu_capability()})")
EOF

failed=() passed=() skipped=()
for name in $PASSES; do
    if [ -z "${PASS_ENV[$name]+set}" ]; then
        echo "simulate_cpus: unknown pass '$name'; passes: $(echo $ORDER)" >&2
        exit 2
    fi
    need=$(needs "$name")
    if [ -n "$need" ] && ! grep -qw "$need" <<<"$flags"; then
        echo "simulate_cpus: $name skipped: this CPU lacks $need"
        skipped+=("$name")
        continue
    fi
    echo "simulate_cpus: $name (${PASS_ENV[$name]:-the kernels this CPU picks})"
    log=/dev/stdout
    [ -n "$LOGS" ] && mkdir -p "$LOGS" && log="$LOGS/$name.log"
    # shellcheck disable=SC2086
    if env ${PASS_ENV[$name]} OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 \
        "$PYTHON" -m pytest -q -n 0 -p no:cacheprovider "${TESTS[@]}" "$@" >"$log" 2>&1; then
        passed+=("$name")
    else
        failed+=("$name")
    fi
    [ -n "$LOGS" ] && tail -n 1 "$log"
done
echo "simulate_cpus: passed: ${passed[*]:-none}; failed: ${failed[*]:-none}; skipped: ${skipped[*]:-none}"
[ ${#failed[@]} -eq 0 ]
