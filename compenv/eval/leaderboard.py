"""Leaderboards: one table per split with a row per agent, written as JSON, markdown and one
self-contained HTML page (:func:`write_leaderboards`), cells with their 95% intervals.

The rows and what may stand side by side are :mod:`compenv.eval.boards`'s (its names are also
this module's: :func:`read_reports`, :func:`build_boards`, :class:`Board`, :class:`Row`).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path

from compenv.eval import html as H
from compenv.eval.boards import (
    COLUMNS,
    FORMAT,
    Board,
    Row,
    agent_identity,
    build_boards,
    comparable_settings,
    read_reports,
)
from compenv.eval.report import METRIC_AXIS_LABELS, Report, ReportError
from compenv.eval.tables import markdown_table
from compenv.io import atomic_write_text, check_output

__all__ = [
    "FORMAT",
    "LEADERBOARD_FILES",
    "Board",
    "Row",
    "agent_identity",
    "board_html",
    "board_markdown",
    "build_boards",
    "comparable_settings",
    "read_reports",
    "write_leaderboards",
]

#: What ``compenv leaderboard`` writes into each split's folder: the file it writes first, then all of them.
LEADERBOARD_FILES = ("leaderboard.json", ("leaderboard.json", "leaderboard.md", "leaderboard.html"))


def _num(x: float | None) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.2f}"


def _with_ci(value: float | None, ci: Sequence[float | None]) -> str:
    lo, hi = ci
    return _num(value) + ("" if lo is None else f" [{_num(lo)}, {_num(hi)}]")


def _cell(row: Row, group: str, stat: str) -> str:
    g = row.groups.get(group)
    return "-" if g is None else _with_ci(g[stat], g[f"{stat}_ci"])


def _gap(row: Row, kind: str = "test") -> str:
    g = row.gap.get(kind)
    return "-" if g is None else _with_ci(g["difference"], g["difference_ci"])


def _setting_lines(board: Board) -> list[str]:
    return [f"- {key}: `{json.dumps(value)}`" for key, value in board.settings.items()]


def board_markdown(board: Board) -> str:
    """The board as markdown: settings, IQM and mean per kind with CIs, the gap, per-task cells, sources."""
    label = METRIC_AXIS_LABELS[board.metric]
    lines = [
        f"# Leaderboard: split `{board.split}`",
        "",
        f"{len(board.rows)} agents ranked by the IQM of their {label} on the test tasks (recombination and novel "
        "together); 95% stratified-bootstrap intervals over runs and episodes (rliable's); the gap is the test "
        "mean minus the train mean. Every row was evaluated with these settings:",
        "",
        *_setting_lines(board),
        "",
        f"## IQM of the {label}",
        "",
    ]
    head = ["#", "agent", "runs", "seeds", "episodes / task", "privileged"]
    facts = [r.facts() for r in board.rows]
    ident = [
        [
            str(i + 1),
            r.label,
            f["runs"],
            ",".join(map(str, f["seeds"])),
            f["episodes per task"],
            "yes" * f["privileged"] or "no",
        ]
        for i, (r, f) in enumerate(zip(board.rows, facts, strict=True))
    ]
    lines.append(
        markdown_table(
            head + [f"{g} IQM" for g in COLUMNS],
            [ident[i] + [_cell(r, g, "iqm") for g in COLUMNS] for i, r in enumerate(board.rows)],
        )
    )
    lines += ["", f"## Mean {label} and the train-test gap", ""]
    gaps = [f"gap {k}" for k in ("test", "recombination", "novel")]
    lines.append(
        markdown_table(
            ["#", "agent"] + [f"{g} mean" for g in COLUMNS] + gaps,
            [
                [str(i + 1), r.label]
                + [_cell(r, g, "mean") for g in COLUMNS]
                + [_gap(r, k) for k in ("test", "recombination", "novel")]
                for i, r in enumerate(board.rows)
            ],
        )
    )
    lines += ["", f"## Per task ({label}, 95% CI)", ""]
    body = []
    for task, kind in board.kinds.items():
        cells = []
        for r in board.rows:
            t = r.tasks.get(task)
            cells.append("-" if t is None else _with_ci(t["score"], t["ci"]))
        body.append([task, kind, *cells])
    lines.append(markdown_table(["task", "kind", *(r.label for r in board.rows)], body))
    lines += ["", "## Sources", ""]
    for r in board.rows:
        lines.append(
            f"- {r.label}: fingerprint `{r.fingerprint or 'none (an older report)'}`; "
            + ", ".join(f"`{s}`" for s in r.sources)
        )
    return "\n".join(lines) + "\n"


def board_html(board: Board) -> str:
    """The board as one self-contained HTML page: the ranked table, per-task cells coloured by score
    (hover: interval, episodes, runs), the settings and the sources."""
    label = METRIC_AXIS_LABELS[board.metric]
    low, high = _scale(board)
    facts = [r.facts() for r in board.rows]
    rows, means = [], []
    for i, (r, f) in enumerate(zip(board.rows, facts, strict=True)):
        cells = [
            H.esc(i + 1),
            f'<span data-detail="{H.esc(r.fingerprint or "no fingerprint")}" title="{H.esc(r.fingerprint or "")}">'
            f"{H.esc(r.label)}</span>",
            H.esc(f["runs"]),
            H.esc(",".join(map(str, f["seeds"]))),
            H.esc(f["episodes per task"]),
            "yes" if f["privileged"] else "no",
        ]
        rows.append(cells + [H.esc(_cell(r, g, "iqm")) for g in COLUMNS])
        means.append(
            cells[:2]
            + [H.esc(_cell(r, g, "mean")) for g in COLUMNS]
            + [H.esc(_gap(r, k)) for k in ("test", "recombination", "novel")]
        )
    header = ["#", "agent", "runs", "seeds", "episodes / task", "privileged"] + [f"{g} IQM" for g in COLUMNS]
    mean_header = (
        ["#", "agent"] + [f"{g} mean" for g in COLUMNS] + [f"gap {k}" for k in ("test", "recombination", "novel")]
    )
    task_rows = []
    for task, kind in board.kinds.items():
        cells = [f'<span class="kind-{H.esc(kind)}">{H.esc(task)}</span>', H.esc(kind)]
        for r in board.rows:
            t = r.tasks.get(task)
            if t is None:
                cells.append("<td>-</td>")
                continue
            detail = (
                f"{r.label} on {task} ({kind})\n{label} {_with_ci(t['score'], t['ci'])}\n"
                f"{t['episodes']} episodes, {t['runs']} run(s)"
            )
            klass = "cell light" if H.light(t["score"], low, high) else "cell"
            cells.append(
                f'<td class="{klass}" style="background:{H.colour(t["score"], low, high)}" '
                f'data-detail="{H.esc(detail)}" title="{H.esc(detail)}">{H.esc(_with_ci(t["score"], t["ci"]))}</td>'
            )
        task_rows.append(cells)
    settings = H.table(["setting", "value"], [[k, json.dumps(v)] for k, v in board.settings.items()])
    sources = "".join(
        f"<li>{H.esc(r.label)}: <code>{H.esc(r.fingerprint or 'no fingerprint')}</code>; "
        + ", ".join(f"<code>{H.esc(s)}</code>" for s in r.sources)
        + "</li>"
        for r in board.rows
    )
    body = (
        f"<h1>Leaderboard: split <code>{H.esc(board.split)}</code></h1>"
        f'<p class="note">{len(board.rows)} agents ranked by the IQM of their {H.esc(label)} on the test tasks '
        "(recombination and novel together); 95% stratified-bootstrap intervals over runs and episodes "
        "(rliable's); the gap is the test mean minus the train mean. Hover a cell for its details.</p>"
        f"<h2>IQM of the {H.esc(label)}</h2>{H.table(header, rows, raw=True)}"
        f"<h2>Mean {H.esc(label)} and the train-test gap</h2>{H.table(mean_header, means, raw=True)}"
        f"<h2>Per task ({H.esc(label)}, 95% CI)</h2>"
        f"{H.table(['task', 'kind', *(r.label for r in board.rows)], task_rows, raw=True)}"
        f"<h2>Settings every row shares</h2>{settings}<h2>Sources</h2><ul>{sources}</ul>"
    )
    return H.page(f"Leaderboard {board.split}", body)


def _scale(board: Board) -> tuple[float, float]:
    if board.metric == "success":
        return 0.0, 1.0
    values = [t["score"] for r in board.rows for t in r.tasks.values() if t["score"] is not None]
    return (min(values), max(values)) if values else (0.0, 1.0)


def write_leaderboards(
    reports: Sequence[Report], out: str | os.PathLike, force: bool = False
) -> tuple[list[Board], dict[str, dict[str, Path]]]:
    """Write ``OUT/SPLIT/leaderboard.{json,md,html}`` for each split of ``reports``; nothing is written
    when a row is refused or a split's folder holds files this command did not write (unless ``force``).
    Returns the boards and the files written for each split."""
    boards = build_boards(reports)
    marker, own = LEADERBOARD_FILES
    for b in boards:
        if not b.split or b.split.startswith(".") or any(c in b.split for c in "/\\"):
            raise ReportError(f"split name {b.split!r} cannot name a folder; allowed: letters, digits, '-', '_', '.'")
    folders = {b.split: Path(out) / b.split for b in boards}
    for folder in folders.values():
        check_output(folder, marker=marker, own=own, force=force)
    written: dict[str, dict[str, Path]] = {}
    for board in boards:
        folder = folders[board.split]
        written[board.split] = {
            "json": atomic_write_text(folder / "leaderboard.json", json.dumps(board.to_dict(), indent=1) + "\n"),
            "markdown": atomic_write_text(folder / "leaderboard.md", board_markdown(board)),
            "html": atomic_write_text(folder / "leaderboard.html", board_html(board)),
        }
    return boards, written
