"""compenv: Meta-World's manipulation tasks as a benchmark of compositional generalization.

``import compenv`` registers ``CompMW/<task>-v0`` for every Meta-World v3 task and
``CompSynth/<task>-v0`` for the 27 tasks of the paper's synthetic process. Nothing heavy is
imported here: Meta-World and MuJoCo load when the first environment is made, scikit-learn when
an identification metric is first asked for.

The code lives in three subpackages: ``compenv.envs`` (environments), ``compenv.tasks`` (catalog
and splits) and ``compenv.eval`` (evaluation, reports, identification). The attribute
``compenv.tasks`` is the :func:`tasks` filter, not the subpackage: import from the subpackage with
``from compenv.tasks.catalog import ...`` or ``from compenv.tasks import splits``.
"""

from __future__ import annotations

from typing import Any

from compenv.envs.vector import make_split_vec, make_task_vec
from compenv.eval.adaptation import AdaptationReport, evaluate_adaptation
from compenv.eval.evaluation import evaluate
from compenv.eval.references import reference_lines
from compenv.eval.report import Report
from compenv.registration import ENTRY_POINTS, make, register_envs  # noqa: F401 - ENTRY_POINTS: read by tests and tools
from compenv.tasks.catalog import TaskSpec, UnknownTaskError, get_family, get_task
from compenv.tasks.filters import tasks
from compenv.tasks.splits import Split, SplitError, available_splits, leave_combinations_out, load_split

__version__ = "0.1.0"

__all__ = [
    "AdaptationReport",
    "Report",
    "evaluate",
    "evaluate_adaptation",
    "ConstantAgent",
    "ExpertAgent",
    "PlannerAgent",
    "RandomAgent",
    "Split",
    "SplitError",
    "TaskSpec",
    "UnknownTaskError",
    "available_splits",
    "block_r2",
    "get_family",
    "get_task",
    "identification",
    "imagination_r2",
    "leave_combinations_out",
    "load_split",
    "make",
    "make_split_vec",
    "make_task_vec",
    "reference_lines",
    "register_envs",
    "synthetic",
    "tasks",
]


#: Names that moved out of the top level, and their module: still found there, with a warning.
_MOVED = {name: "compenv.io" for name in ("atomic_path", "atomic_write_bytes", "atomic_write_text")}


def __getattr__(name: str) -> Any:
    if name in _MOVED:
        import importlib
        import warnings

        warnings.warn(
            f"compenv.{name} moved to {_MOVED[name]}.{name}: import it from there", DeprecationWarning, stacklevel=2
        )
        return getattr(importlib.import_module(_MOVED[name]), name)
    # the reference agents import Meta-World's scripted policies: load them only when asked for
    if name in ("ConstantAgent", "ExpertAgent", "PlannerAgent", "RandomAgent"):
        from compenv import reference

        return getattr(reference, name)
    # CompSynth and its identification metrics (scikit-learn): loaded when first used
    if name == "synthetic":
        import importlib

        return importlib.import_module("compenv.synthetic")
    # offline datasets (Minari): loaded when first used
    if name == "datasets":
        import importlib

        return importlib.import_module("compenv.datasets")
    if name == "identification":
        from compenv.eval import identification

        return identification
    if name in ("block_r2", "imagination_r2"):
        from compenv.eval import identification

        return getattr(identification, name)
    raise AttributeError(f"module 'compenv' has no attribute {name!r}")


register_envs()
