"""A scenario's report as one self-contained HTML page (report.html beside report.json): the
figures, and three plots drawn as inline SVG (no script, no library, nothing fetched): the
pieces done over the run's time, where a cycle's time goes phase by phase, and the faults
on the run's timeline. Times are s of the run's time (from the cell's start)."""

from __future__ import annotations

import math
from html import escape
from typing import Any

#: the plots' size, px, and their margins for the axes' labels
WIDTH, HEIGHT, LEFT, BOTTOM = 640, 220, 56, 28
PHASE_ROW = 22  # px per phase in the breakdown


def page(report: dict[str, Any]) -> str:
    """The page for `report` (twin/scenario.py's report.json)."""
    name = escape(str(report["scenario"]).rsplit("/", 1)[-1])
    return "\n".join([
        "<!doctype html>", '<html lang="en"><head><meta charset="utf-8">',
        f"<title>armtwin scenario {name}</title>", f"<style>{STYLE}</style></head><body>",
        f"<h1>Scenario {name}: {escape(str(report['verdict']))}</h1>",
        _figures(report),
        "<h2>Pieces done over the run's time</h2>", _throughput(report),
        "<h2>Where a cycle's time goes (s per piece done, each visit's p50 / p90)</h2>",
        _phases(report.get("phases") or {}),
        "<h2>Faults raised</h2>", _faults(report),
        "<h2>Every piece</h2>", _pieces(report["pieces"]), "</body></html>", ""])


STYLE = ("body{font:14px system-ui,sans-serif;margin:1.5em;color:#222;max-width:60em}"
         "table{border-collapse:collapse}td,th{padding:2px 8px;text-align:left;"
         "border-bottom:1px solid #ddd}svg{display:block;margin:.5em 0}"
         ".axis{stroke:#555}.grid{stroke:#ddd}text{font:11px system-ui,sans-serif;fill:#333}")


def _fmt(value: Any, digits: int = 2) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return escape(str(value))


def _figures(r: dict[str, Any]) -> str:
    cycle = r["cycle_s"]
    worst = r["worst_tracking_error_rad"]
    rows = [
        ("pieces done", r["pieces_done"]), ("the run's time, s", r["time_s"]),
        ("picks per minute", r["picks_per_minute"]),
        ("cycle p50 / p90 / max, s", " / ".join(_fmt(cycle[k]) for k in ("p50", "p90", "max"))),
        ("counts", ", ".join(f"{k} {v}" for k, v in sorted(r["counts"].items())) or "-"),
        ("retries", r["retries"]), ("rejected (chute)", r["rejected"]),
        ("operator's answers", ", ".join(f"{k} {v}" for k, v in r["answers"].items()) or "-"),
        ("faults raised", ", ".join(f"{k} {v}" for k, v in r["faults"].items()) or "none"),
        ("worst tracking error, mrad", None if worst is None else 1000.0 * worst),
        ("homed at, s of the cell's time", r.get("homing_s")),
        ("settings set for this run", ", ".join(f"{k} = {v}" for k, v in
                                                r["settings"].items()) or "the file's"),
        ("faster than real time", r["x_real_time"])]
    body = "".join(f"<tr><th>{escape(k)}</th><td>{_fmt(v)}</td></tr>" for k, v in rows)
    return f"<table>{body}</table>"


def _ticks(top: float, count: int = 5) -> list[float]:
    """Round tick values from 0 to at least `top`."""
    if top <= 0:
        return [0.0, 1.0]
    raw = top / count
    step = 10 ** math.floor(math.log10(raw))
    step *= next(m for m in (1, 2, 5, 10) if m * step >= raw)
    return [i * step for i in range(math.ceil(top / step) + 1)]


def _axes(xs: list[float], ys: list[float], xlabel: str,
          ylabel: str | None) -> tuple[str, Any, Any]:
    """Axes with grid lines for ticks `xs`, `ys` (labelled unless `ylabel` is None); the SVG
    and the two scale functions."""
    plot_w, plot_h = WIDTH - LEFT - 10, HEIGHT - BOTTOM - 10

    def sx(x: float) -> float:
        return LEFT + plot_w * x / xs[-1]

    def sy(y: float) -> float:
        return 10 + plot_h * (1 - y / ys[-1])

    parts = []
    for x in xs:
        parts.append(f'<line class="grid" x1="{sx(x):.1f}" y1="10" x2="{sx(x):.1f}" '
                     f'y2="{sy(0):.1f}"/><text x="{sx(x):.1f}" y="{HEIGHT - 12}" '
                     f'text-anchor="middle">{x:g}</text>')
    for y in ys:
        parts.append(f'<line class="grid" x1="{LEFT}" y1="{sy(y):.1f}" x2="{WIDTH - 10}" '
                     f'y2="{sy(y):.1f}"/>' + ("" if ylabel is None else
                     f'<text x="{LEFT - 6}" y="{sy(y) + 4:.1f}" text-anchor="end">{y:g}</text>'))
    parts.append(f'<line class="axis" x1="{LEFT}" y1="{sy(0):.1f}" x2="{WIDTH - 10}" '
                 f'y2="{sy(0):.1f}"/><line class="axis" x1="{LEFT}" y1="10" x2="{LEFT}" '
                 f'y2="{sy(0):.1f}"/>')
    parts.append(f'<text x="{WIDTH - 10}" y="{HEIGHT}" text-anchor="end">{escape(xlabel)}'
                 f'</text><text x="4" y="10">{escape(ylabel or "")}</text>')
    return "".join(parts), sx, sy


def _throughput(r: dict[str, Any]) -> str:
    done = r.get("timeline", {}).get("done_s", [])
    end = max([r["time_s"] or 0.0, *done]) or 1.0
    grid, sx, sy = _axes(_ticks(end), _ticks(max(len(done), 1)), "s", "pieces")
    points = [(0.0, 0)]
    for i, t in enumerate(done, 1):
        points += [(t, i - 1), (t, i)]
    points.append((end, len(done)))
    line = " ".join(f"{sx(t):.1f},{sy(n):.1f}" for t, n in points)
    return (f'<svg width="{WIDTH}" height="{HEIGHT}" role="img" aria-label="pieces done '
            f'over time">{grid}<polyline points="{line}" fill="none" stroke="#1565c0" '
            f'stroke-width="2"/></svg>')


def _phases(phases: dict[str, dict[str, float]]) -> str:
    if not phases:
        return "<p>no cycle ran</p>"
    top = max(p["per_piece"] for p in phases.values())
    height = PHASE_ROW * len(phases) + 10
    scale = (WIDTH - 260) / top if top > 0 else 0.0
    rows = []
    for i, (phase, p) in enumerate(phases.items()):
        y = 5 + i * PHASE_ROW
        rows.append(f'<text x="0" y="{y + 14}">{escape(phase)}</text><rect x="90" y="{y + 3}" '
                    f'width="{scale * p["per_piece"]:.1f}" height="{PHASE_ROW - 6}" '
                    f'fill="#2e7d32"/><text x="{96 + scale * p["per_piece"]:.1f}" '
                    f'y="{y + 14}">{p["per_piece"]:.2f} s ({p["p50"]:.2f} / {p["p90"]:.2f})'
                    f'</text>')
    return (f'<svg width="{WIDTH}" height="{height}" role="img" aria-label="the cycle\'s '
            f'phases">{"".join(rows)}</svg>')


def _faults(r: dict[str, Any]) -> str:
    faults = r.get("timeline", {}).get("faults", [])
    if not faults:
        return "<p>none</p>"
    end = max([r["time_s"] or 0.0, *(f["t"] for f in faults)]) or 1.0
    codes = sorted({f["code"] for f in faults})
    grid, sx, _ = _axes(_ticks(end), [0.0, float(len(codes))], "s", None)
    rows = HEIGHT - BOTTOM - 10
    marks = []
    for i, code in enumerate(codes):
        y = 10 + rows * (i + 0.5) / len(codes)
        marks.append(f'<text x="{LEFT + 4}" y="{y - 6:.1f}">{escape(code)}</text>')
        for f in faults:
            if f["code"] == code:
                marks.append(f'<circle cx="{sx(f["t"]):.1f}" cy="{y:.1f}" r="4" '
                             f'fill="#c62828"><title>{escape(code)} at {f["t"]:.1f} s'
                             f'</title></circle>')
    return (f'<svg width="{WIDTH}" height="{HEIGHT}" role="img" aria-label="faults over '
            f'time">{grid}{"".join(marks)}</svg>')


def _pieces(pieces: list[dict[str, Any]]) -> str:
    head = ("record", "id", "status", "sorted_as", "destination", "attempts", "cycle_time",
            "reason")
    rows = "".join("<tr>" + "".join(f"<td>{_fmt(p[k])}</td>" for k in head) + "</tr>"
                   for p in pieces)
    return ("<table><tr>" + "".join(f"<th>{k.replace('_', ' ')}</th>" for k in head) +
            f"</tr>{rows}</table>")
