"""Where the repository and the tests' data are, from any folder of the test tree (tests mirror the package tree)."""

from pathlib import Path

#: the repository's root: the first folder above this file that holds ``pyproject.toml``
ROOT = next(p for p in Path(__file__).resolve().parents if (p / "pyproject.toml").is_file())
#: small real files the tests read (old run folders, report numbers): ``tests/data``
DATA = ROOT / "tests" / "data"


def load_script(relative: str):
    """The module of a script outside the packages (``scripts/x.py``, ``benchmarks/y.py``), imported from its file."""
    import importlib.util

    path = ROOT / relative
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
