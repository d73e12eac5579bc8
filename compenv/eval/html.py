"""Self-contained HTML pieces: a page with its style and script inlined, tables, and SVG figures
(heatmap cells, bars with intervals, curves with bands) whose marks show their details on hover.

Nothing is fetched: no CDN, no font, no image file; a page opens offline as one file. Each mark
carries its details twice: an SVG ``<title>`` (the browser's own tooltip) and ``data-detail``,
which the page's script shows in a box beside the pointer.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from typing import Any

__all__ = ["bars_svg", "colour", "curves_svg", "esc", "page", "table"]

STYLE = """
body{font-family:system-ui,-apple-system,"Segoe UI",Helvetica,Arial,sans-serif;margin:1.2em 2em;color:#222;
background:#fff;max-width:1400px}
h1{font-size:1.35em;margin:.2em 0 .5em}h2{font-size:1.1em;margin:1.4em 0 .4em;border-bottom:1px solid #ddd}
table{border-collapse:collapse;font-size:.85em;margin:.4em 0}
th,td{border:1px solid #ddd;padding:.2em .5em;text-align:right;white-space:nowrap}
th{background:#f3f3f3}td:first-child,th:first-child,td:nth-child(2),th:nth-child(2){text-align:left}
td.cell{color:#fff;min-width:5.5em}td.cell.light{color:#000}
.note{color:#555;font-size:.85em;max-width:70em}
svg text{font-family:inherit}
#detail{position:fixed;display:none;pointer-events:none;background:#fffbe6;border:1px solid #aaa;
padding:.3em .5em;font-size:.8em;white-space:pre;z-index:10;box-shadow:1px 1px 3px #0003}
.kind-train{color:#555}.kind-recombination{color:#1f77b4}.kind-novel{color:#d62728}
"""

SCRIPT = """
(function () {
  var box = document.getElementById("detail");
  document.addEventListener("mousemove", function (event) {
    var mark = event.target.closest ? event.target.closest("[data-detail]") : null;
    if (!mark) { box.style.display = "none"; return; }
    box.textContent = mark.getAttribute("data-detail");
    box.style.display = "block";
    box.style.left = (event.clientX + 14) + "px";
    box.style.top = (event.clientY + 12) + "px";
  });
})();
"""

#: The kinds' colours, as in the PNG plots (matplotlib's tab:gray, tab:blue, tab:red).
KIND_HEX = {"train": "#7f7f7f", "recombination": "#1f77b4", "novel": "#d62728", "test": "#1f77b4"}


def esc(value: Any) -> str:
    """``value`` as text safe inside HTML (and inside an attribute's quotes)."""
    return html.escape(str(value), quote=True)


def colour(value: float | None, low: float = 0.0, high: float = 1.0) -> str:
    """Viridis' colour of ``value`` on the scale ``low`` .. ``high`` (``#hex``; light gray where there is none)."""
    if value is None or not math.isfinite(value):
        return "#eeeeee"
    from matplotlib import colormaps

    t = 0.5 if high <= low else min(1.0, max(0.0, (value - low) / (high - low)))
    r, g, b, _ = colormaps["viridis"](t)
    return f"#{round(r * 255):02x}{round(g * 255):02x}{round(b * 255):02x}"


def light(value: float | None, low: float = 0.0, high: float = 1.0) -> bool:
    """Whether viridis is light at ``value`` (then text on it is black, else white)."""
    return value is not None and math.isfinite(value) and (high <= low or (value - low) / (high - low) >= 0.6)


def page(title: str, body: str) -> str:
    """A whole HTML document: ``body`` with the style and the hover script inlined."""
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{esc(title)}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n"
        f'{body}\n<div id="detail"></div>\n<script>{SCRIPT}</script>\n</body>\n</html>\n'
    )


def table(header: Sequence[str], rows: Sequence[Sequence[str]], raw: bool = False) -> str:
    """An HTML table; cells are escaped unless ``raw`` (then each is HTML already, ``<td>`` included or not)."""
    head = "".join(f"<th>{esc(h)}</th>" for h in header)
    body = []
    for row in rows:
        cells = [c if raw and c.startswith("<td") else f"<td>{c if raw else esc(c)}</td>" for c in row]
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _mark(shape: str, detail: str) -> str:
    """An SVG element (``shape`` without its closing ``/>``) with its hover details."""
    return f'{shape} data-detail="{esc(detail)}"><title>{esc(detail)}</title></{shape.split()[0][1:]}>'


def bars_svg(
    groups: Sequence[tuple[str, Sequence[dict[str, Any]]]],
    ylabel: str,
    low: float = 0.0,
    high: float = 1.0,
    legend: Sequence[tuple[str, str]] = (),
) -> str:
    """Bars with 95% intervals: ``groups`` are ``(label, bars)``, each bar ``{"value", "ci", "colour", "detail"}``
    (``value`` None: no bar, a dash); a dot marks each value, so that a value at ``low`` still shows."""
    # the left margin holds the axis' numbers and the first rotated label (up to ~18 characters)
    top, plot_h, bottom, left = 26, 180, 110, 96
    width = max(360, left + 16 + sum(max(1, len(bars)) * 16 + 10 for _, bars in groups))
    height = top + plot_h + bottom
    span = (high - low) or 1.0

    def y(v: float) -> float:
        return top + plot_h - (min(max(v, low), high) - low) / span * plot_h

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" role="img">']
    for tick in range(5):
        v = low + span * tick / 4
        out.append(f'<line x1="{left}" x2="{width - 8}" y1="{y(v):.1f}" y2="{y(v):.1f}" stroke="#e5e5e5"/>')
        out.append(f'<text x="{left - 4}" y="{y(v) + 3:.1f}" font-size="10" text-anchor="end">{v:.3g}</text>')
    out.append(
        f'<text x="{left - 36}" y="{top + plot_h / 2:.0f}" font-size="11" text-anchor="middle" '
        f'transform="rotate(-90 {left - 36} {top + plot_h / 2:.0f})">{esc(ylabel)}</text>'
    )
    x = left + 8
    for label, bars in groups:
        start = x
        for bar in bars:
            value = bar.get("value")
            if value is None:
                out.append(f'<text x="{x + 7}" y="{y(low) - 3:.1f}" font-size="10" text-anchor="middle">-</text>')
            else:
                base = y(max(low, min(0.0, high)) if low < 0 < high else low)
                top_y = y(value)
                out.append(
                    _mark(
                        f'<rect x="{x}" y="{min(top_y, base):.1f}" width="14" height="{abs(base - top_y):.1f}" '
                        f'fill="{bar["colour"]}" fill-opacity="0.85"',
                        bar["detail"],
                    )
                )
                lo, hi = bar.get("ci") or (None, None)
                if lo is not None and hi is not None and math.isfinite(lo) and math.isfinite(hi):
                    out.append(
                        f'<line x1="{x + 7}" x2="{x + 7}" y1="{y(lo):.1f}" y2="{y(hi):.1f}" stroke="#000" '
                        'stroke-width="1.2"/>'
                    )
                    for end in (lo, hi):
                        out.append(
                            f'<line x1="{x + 4}" x2="{x + 10}" y1="{y(end):.1f}" y2="{y(end):.1f}" stroke="#000"/>'
                        )
                out.append(
                    _mark(
                        f'<circle cx="{x + 7}" cy="{top_y:.1f}" r="3.2" fill="{bar["colour"]}" stroke="#000" '
                        'stroke-width="0.6"',
                        bar["detail"],
                    )
                )
            x += 16
        centre = (start + x - 2) / 2
        out.append(
            f'<text x="{centre:.1f}" y="{top + plot_h + 12}" font-size="10" text-anchor="end" '
            f'transform="rotate(-55 {centre:.1f} {top + plot_h + 12})">{esc(label)}</text>'
        )
        x += 10
    out.append(f'<line x1="{left}" x2="{width - 8}" y1="{y(low):.1f}" y2="{y(low):.1f}" stroke="#000"/>')
    lx = left
    for name, hexcolour in legend:
        out.append(f'<rect x="{lx}" y="6" width="11" height="11" fill="{hexcolour}"/>')
        out.append(f'<text x="{lx + 15}" y="15" font-size="11">{esc(name)}</text>')
        lx += 24 + 7 * len(name)
    out.append("</svg>")
    return "".join(out)


def curves_svg(
    series: Sequence[tuple[str, str, Sequence[tuple[float, float, float | None, float | None]]]],
    xlabel: str,
    ylabel: str,
    low: float | None = None,
    high: float | None = None,
) -> str:
    """Curves with 95% bands: ``series`` are ``(name, colour, points)``, each point ``(x, y, lo, hi)``."""
    xs = [p[0] for _, _, pts in series for p in pts]
    ys = [v for _, _, pts in series for p in pts for v in p[1:] if v is not None and math.isfinite(v)]
    if not xs or not ys:
        return '<p class="note">no points to draw</p>'
    x0, x1 = min(xs), max(xs)
    y0 = min(ys) if low is None else low
    y1 = max(ys) if high is None else high
    x1, y1 = (x1 if x1 > x0 else x0 + 1), (y1 if y1 > y0 else y0 + 1)
    width, height, left, top, plot_w, plot_h = 520, 270, 56, 24, 440, 190

    def px(v: float) -> float:
        return left + (v - x0) / (x1 - x0) * plot_w

    def py(v: float) -> float:
        return top + plot_h - (v - y0) / (y1 - y0) * plot_h

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" role="img">']
    out.append(f'<rect x="{left}" y="{top}" width="{plot_w}" height="{plot_h}" fill="none" stroke="#999"/>')
    for tick in range(5):
        vy, vx = y0 + (y1 - y0) * tick / 4, x0 + (x1 - x0) * tick / 4
        out.append(f'<text x="{left - 4}" y="{py(vy) + 3:.1f}" font-size="10" text-anchor="end">{vy:.3g}</text>')
        out.append(
            f'<text x="{px(vx):.1f}" y="{top + plot_h + 13}" font-size="10" text-anchor="middle">{vx:.4g}</text>'
        )
    out.append(
        f'<text x="{left + plot_w / 2}" y="{height - 6}" font-size="11" text-anchor="middle">{esc(xlabel)}</text>'
    )
    out.append(
        f'<text x="12" y="{top + plot_h / 2}" font-size="11" text-anchor="middle" '
        f'transform="rotate(-90 12 {top + plot_h / 2})">{esc(ylabel)}</text>'
    )
    for i, (name, hexcolour, pts) in enumerate(series):
        pts = sorted(pts)
        band = [(x, lo, hi) for x, _, lo, hi in pts if lo is not None and hi is not None]
        band = [(x, lo, hi) for x, lo, hi in band if math.isfinite(lo) and math.isfinite(hi)]
        if len(band) > 1:
            edge = [f"{px(x):.1f},{py(hi):.1f}" for x, _, hi in band] + [
                f"{px(x):.1f},{py(lo):.1f}" for x, lo, _ in reversed(band)
            ]
            out.append(f'<polygon points="{" ".join(edge)}" fill="{hexcolour}" fill-opacity="0.18" stroke="none"/>')
        line = " ".join(f"{px(x):.1f},{py(v):.1f}" for x, v, _, _ in pts)
        out.append(f'<polyline points="{line}" fill="none" stroke="{hexcolour}" stroke-width="1.8"/>')
        for x, v, lo, hi in pts:
            ci = f" [{lo:.3f}, {hi:.3f}]" if lo is not None and hi is not None else ""
            out.append(
                _mark(
                    f'<circle cx="{px(x):.1f}" cy="{py(v):.1f}" r="3" fill="{hexcolour}"',
                    f"{name}\n{xlabel} {x:g}: {v:.3f}{ci}",
                )
            )
        out.append(f'<rect x="{left + 8}" y="{top + 6 + 15 * i}" width="11" height="11" fill="{hexcolour}"/>')
        out.append(f'<text x="{left + 23}" y="{top + 15 + 15 * i}" font-size="11">{esc(name)}</text>')
    out.append("</svg>")
    return "".join(out)
