"""Markdown tables: the one renderer of the report and identification tables."""

from __future__ import annotations

from collections.abc import Iterable, Sequence


def markdown_table(header: Sequence[object], rows: Iterable[Sequence[object]], aligned: bool = False) -> str:
    """A markdown table of ``header`` and ``rows`` (cells as ``str``), one line per row.

    ``aligned`` pads every column to its widest cell (the first left-aligned, the others
    right-aligned: numbers line up in plain text too); otherwise cells are written as they are.
    """
    cells = [[str(c) for c in header], *([str(c) for c in row] for row in rows)]
    if any(len(row) != len(cells[0]) for row in cells):
        raise ValueError(f"every row needs {len(cells[0])} cells, got {sorted({len(row) for row in cells})}")
    if aligned:
        widths = [max(len(row[i]) for row in cells) for i in range(len(cells[0]))]
        cells = [
            [c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(row, widths, strict=True))] for row in cells
        ]
        rule = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    else:
        rule = "|" + "|".join("---" for _ in cells[0]) + "|"
    lines = ["| " + " | ".join(row) + " |" for row in cells]
    lines.insert(1, rule)
    return "\n".join(lines)
