"""The shape of the code, as the renovation left it: no function takes more than six positional
parameters (the rest are keyword-only), and a module over 400 lines says why in its docstring
(a paragraph that opens ``Over 400 lines, for a reason:``). Read from the source, like the layering.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

from project_paths import ROOT

FOLDERS = ("compenv", "agents", "benchmarks", "scripts")
MAX_POSITIONAL = 6
MAX_LINES = 400
REASON = "Over 400 lines, for a reason:"


def _sources() -> list[Path]:
    return sorted(p for folder in FOLDERS for p in (ROOT / folder).rglob("*.py"))


def too_many_positional(path: Path) -> list[str]:
    """``file:line name (n)`` for each function of ``path`` with more than six positional parameters
    (``self`` and ``cls`` not counted)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            names = [a.arg for a in node.args.posonlyargs + node.args.args if a.arg not in ("self", "cls")]
            if len(names) > MAX_POSITIONAL:
                out.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({len(names)})")
    return out


def long_without_reason(path: Path) -> str | None:
    """``file (n lines)`` when ``path`` is over 400 lines and its docstring gives no reason."""
    text = path.read_text()
    lines = text.count("\n")
    if lines <= MAX_LINES:
        return None
    doc = ast.get_docstring(ast.parse(text, str(path))) or ""
    return None if REASON in doc else f"{path.relative_to(ROOT)} ({lines} lines)"


def test_no_function_takes_more_than_six_positional_parameters():
    found = [hit for path in _sources() for hit in too_many_positional(path)]
    assert not found, "make the parameters past the sixth keyword-only (a bare *):\n" + "\n".join(found)


def test_every_long_module_says_why():
    found = [hit for path in _sources() if (hit := long_without_reason(path))]
    assert not found, f"split these modules, or say why not in a paragraph opening {REASON!r}:\n" + "\n".join(found)


def test_the_checks_see_what_they_look_for(tmp_path, monkeypatch):
    """Both checks find a case of their rule and pass its fixed form."""
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    crowded = tmp_path / "crowded.py"
    crowded.write_text("class A:\n    def f(self, a, b, c, d, e, f, g):\n        pass\n")
    assert too_many_positional(crowded) == ["crowded.py:2 f (7)"]
    crowded.write_text("class A:\n    def f(self, a, b, c, d, e, f, *, g):\n        pass\n")
    assert too_many_positional(crowded) == []
    long = tmp_path / "long.py"
    long.write_text('"""A module."""\n' + "x = 1\n" * MAX_LINES)
    assert long_without_reason(long) == f"long.py ({MAX_LINES + 1} lines)"
    long.write_text(f'"""A module.\n\n{REASON} one table.\n"""\n' + "x = 1\n" * MAX_LINES)
    assert long_without_reason(long) is None
