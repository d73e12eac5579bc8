#!/usr/bin/env bash
# `make mutate`: mutation testing (mutmut) of the core modules' key functions against a fast test
# subset, on a snapshot of the committed tree (build/mutate, so that edits in the working tree
# neither disturb a run nor get mutated). Writes the score and every surviving mutant (with its
# diff) to build/mutate/survivors.txt and prints the summary; docs/mutation.md records the result.
# MUTATE_CHILDREN (default 1) parallel mutants; MUTATE_REF (default HEAD) the commit to snapshot.
#
# Results are kept between runs: a run stopped part-way (or starved of CPU) continues with the
# mutants that have no result yet, and after a new commit mutmut re-runs only the mutants of the
# functions whose code changed (and the survivors of functions that changed tests now reach).
# MUTATE_RERUN=1 re-runs every selected mutant; MUTATE_FRESH=1 deletes the results first.
# Priority: nice 19 here; on a shared machine with autogroups, start it in its own session with
# its autogroup at 19 too (docs/mutation.md, "The command").
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
VENV=$ROOT/.venv
WORK=$ROOT/build/mutate
REF=${MUTATE_REF:-HEAD}
CHILDREN=${MUTATE_CHILDREN:-1}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1
# llvmpipe (software OpenGL) without its rasterizer threads: mutmut forks each mutant's process from
# one that has already rendered in the clean and stats runs, and a forked child of a process with
# llvmpipe's threads waits forever on a lock one of them held (seen: every Renderer mutant hung)
export LP_NUM_THREADS=0

# the functions that carry the behaviours the issue names (fnmatch patterns on mutmut's names;
# mutmut writes a method of class C as xǁCǁmethod)
PATTERNS=(
    "compenv.envs.metaworld_env.xǁCompMWEnvǁstep__mutmut_*"
    "compenv.envs.rendering.xǁRendererǁview__mutmut_*"
    "compenv.envs.rendering.xǁRendererǁrender__mutmut_*"
    "compenv.tasks.splits.x_parse_split__mutmut_*"
    "compenv.eval.stats.x_interquartile_mean__mutmut_*"
    "compenv.eval.stats.x_percentile_ci__mutmut_*"
    "compenv.eval.stats.x_bootstrap_means__mutmut_*"
    "compenv.eval.stats.x_stratified_bootstrap__mutmut_*"
    "compenv.eval.stats.x_wilson_interval__mutmut_*"
    "compenv.eval.summary.x_per_task__mutmut_*"
    "compenv.eval.summary.x_aggregates__mutmut_*"
    "compenv.eval.adaptation.xǁAdaptationReportǁarea_under_curve__mutmut_*"
    "agents.wm3c.world_model.x_categorical_kl__mutmut_*"
    "agents.wm3c.world_model.xǁWorldModelǁloss__mutmut_*"
    "agents.wm3c.masks.x_cosine_schedule__mutmut_*"
    "agents.wm3c.masks.x_sparsity_penalty__mutmut_*"
    "agents.wm3c.masks.xǁ_StraightThroughGateǁ*"
    "agents.wm3c.masks.xǁGatedMaskǁpre_gate__mutmut_*"
    "agents.wm3c.masks.xǁGatedMaskǁforward__mutmut_*"
    "agents.wm3c.mine.xǁMINEGroupǁforward__mutmut_*"
    "agents.wm3c.mine.xǁMINEGroupǁdv_bound__mutmut_*"
    "agents.wm3c.mine.xǁMINEGroupǁestimator_loss__mutmut_*"
    "agents.wm3c.mine.xǁMINEGroupǁfrozen_bound__mutmut_*"
    "agents.wm3c.mine.x_build_inputs__mutmut_*"
    "agents.wm3c.mine.x_mi_objective__mutmut_*"
    "agents.wm3c.mine.x_token_onehot__mutmut_*"
    "agents.mtsac.sac.xǁMultiTaskSACǁtrain__mutmut_*"
    "agents.mtsac.sac.xǁMultiTaskSACǁ_actor_from_features__mutmut_*"
)

if [ ! -x "$VENV/bin/mutmut" ]; then
    echo "mutate: mutmut is missing from .venv (make setup installs the test extras)" >&2
    exit 2
fi
if [ "${MUTATE_FRESH:-0}" = 1 ]; then
    rm -rf "$WORK"
fi
STAGE=$ROOT/build/mutate-stage
rm -rf "$STAGE"
mkdir -p "$STAGE" "$WORK"
git archive "$REF" compenv agents task_splits tests pyproject.toml setup.cfg | tar -x -C "$STAGE"
cat scripts/mutmut.toml >> "$STAGE/pyproject.toml"
"$VENV/bin/python" scripts/mutate_run.py sync "$STAGE" "$WORK" scripts/mutmut.toml
rm -rf "$STAGE"
cd "$WORK"
echo "mutate: snapshot of $(git -C "$ROOT" rev-parse --short "$REF") in $WORK; $CHILDREN child process(es)"
start=$(date +%s)
nice -n 19 "$VENV/bin/python" "$ROOT/scripts/mutate_run.py" run "$CHILDREN" "${PATTERNS[@]}" > run.log 2>&1 || true
end=$(date +%s)
"$VENV/bin/python" "$ROOT/scripts/mutation_summary.py" "$WORK" "$ROOT/scripts/mutmut.toml" "$((end - start))" "${PATTERNS[@]}"
