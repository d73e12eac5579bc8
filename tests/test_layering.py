"""The import graph follows DESIGN.md's layers: no import cycle, no import from a module up to its own
package's ``__init__``, ``compenv`` never imports ``agents``, and agents reach the suite only through
its public modules. The graph is read from the source (function-level imports included: a loop
hidden in a function is still a loop); each suite module is also imported alone in a fresh
interpreter.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest
from project_paths import ROOT

PACKAGES = ("compenv", "agents")
#: The suite's modules that an agent may import: its public face and the shared file utilities.
AGENT_VISIBLE = ("compenv", "compenv.datasets", "compenv.io", "compenv.synthetic")


def _modules() -> dict[str, Path]:
    """Every module of the packages, by dotted name (a package by its ``__init__.py``)."""
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


MODULES = _modules()


def _is_package(name: str) -> bool:
    return MODULES[name].name == "__init__.py"


def _imports(name: str) -> list[tuple[str, int]]:
    """``(imported module, line)`` for every import statement of module ``name``, at any depth.

    ``from P import x`` counts as an import of ``P.x`` when that is a module, else of ``P``.
    """
    package = name if _is_package(name) else name.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(MODULES[name].read_text(), str(MODULES[name]))):
        if isinstance(node, ast.Import):
            out += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                out.append((sub if sub in MODULES else base, node.lineno))
    return [(target, line) for target, line in out if target.split(".")[0] in PACKAGES]


GRAPH = {name: _imports(name) for name in MODULES}


def _ancestors(name: str) -> set[str]:
    parts = name.split(".")
    return {".".join(parts[:i]) for i in range(1, len(parts))}


def test_no_import_goes_up_to_its_own_package_init():
    upward = [
        f"{MODULES[name].relative_to(ROOT)}:{line} imports {target}"
        for name, imports in GRAPH.items()
        for target, line in imports
        if target in _ancestors(name)
    ]
    assert not upward, (
        "imports from a module up to its own package's __init__ (import the module that holds the name):\n"
        + "\n".join(upward)
    )


def test_compenv_never_imports_agents_and_agents_use_the_public_suite():
    wrong = []
    for name, imports in GRAPH.items():
        for target, line in imports:
            where = f"{MODULES[name].relative_to(ROOT)}:{line} imports {target}"
            if name.startswith("compenv") and target.split(".")[0] == "agents":
                wrong.append(f"{where} (the suite knows no agent)")
            if name.startswith("agents") and target.split(".")[0] == "compenv" and target not in AGENT_VISIBLE:
                wrong.append(f"{where} (agents use {', '.join(AGENT_VISIBLE)} only)")
    assert not wrong, "\n".join(wrong)


def _cycles() -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w, _ in GRAPH[v]:
            if w not in MODULES:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in MODULES:
        if v not in index:
            visit(v)
    return found


def test_no_import_cycles():
    cycles = _cycles()
    described = []
    for cycle in cycles:
        ties = [f"    {a} -> {b} (line {line})" for a in cycle for b, line in GRAPH[a] if b in cycle]
        described.append(" <-> ".join(cycle) + "\n" + "\n".join(ties))
    assert not cycles, "import cycles:\n" + "\n".join(described)


def test_the_check_sees_a_function_level_loop_and_an_upward_import(tmp_path, monkeypatch):
    """The checks above are real: they find a loop hidden in a function and an import of the package's ``__init__``."""
    pkg = tmp_path / "compenv"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("from compenv.a import f\n")
    (pkg / "a.py").write_text("def f():\n    from compenv.b import g\n    return g\n")
    (pkg / "b.py").write_text("from compenv.a import f\ng = f\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "c.py").write_text("from compenv import f\nfrom compenv.sub import d\n")
    (pkg / "sub" / "d.py").write_text("")
    (tmp_path / "agents").mkdir()
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    modules = _modules()
    monkeypatch.setattr(sys.modules[__name__], "MODULES", modules)
    monkeypatch.setattr(sys.modules[__name__], "GRAPH", {name: _imports(name) for name in modules})
    assert _cycles() == [["compenv.a", "compenv.b"]]
    with pytest.raises(AssertionError, match=r"compenv/sub/c\.py:1 imports compenv\b"):
        test_no_import_goes_up_to_its_own_package_init()


SUITE_MODULES = sorted(name for name in MODULES if name.split(".")[0] == "compenv")


@pytest.mark.parametrize("module", SUITE_MODULES)
def test_each_suite_module_imports_alone_in_a_fresh_interpreter(module):
    # the agents' modules are left out here (torch alone takes seconds per interpreter): the agents'
    # tests import them, and the static checks above cover their graph
    proc = subprocess.run(
        [sys.executable, "-c", f"import {module}"], capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert proc.returncode == 0, f"import {module} failed alone:\n{proc.stderr[-2000:]}"
