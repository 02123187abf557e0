"""`studio watch --timeline FILE.html`: p and the tracked state of each recognizer over time, events marked.

One self-contained file of inline SVG (the robot is offline: no CDN, no script, no plotting dependency). Each
recognizer gets a panel: the frames' p as dots, the smoothed p as a line, the tracked state as a coloured band
under it, and a vertical line at each event (at its backdated time) with the new state's name.
"""

from __future__ import annotations

import html
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from studio.atomic import write_text_atomic

WIDTH, PANEL_H, BAND_H, PAD_L, PAD_R, PAD_T = 960, 150, 14, 50, 20, 22
MAX_POINTS = 4000  # per recognizer: a long stream is thinned evenly, events are always drawn
COLOURS = {"positive": "#2a9d8f", "negative": "#e76f51", None: "#cccccc"}


def _thin(rows: Sequence[Any]) -> Sequence[Any]:
    if len(rows) <= MAX_POINTS:
        return rows
    step = len(rows) / MAX_POINTS
    return [rows[int(i * step)] for i in range(MAX_POINTS)]


def _ticks(span: float) -> list[float]:
    """Round times from the stream's start, at most about ten of them."""
    step = 1e-3
    while span / step > 10:
        for m in (2, 2.5, 2):
            step *= m
            if span / step <= 10:
                break
    return [round(i * step, 6) for i in range(int(span / step) + 1)]


def render(
    frames: Sequence[Mapping[str, Any]],
    events: Sequence[Mapping[str, Any]],
    states: Mapping[str, Sequence[str]],
    title: str = "studio watch",
) -> str:
    """The HTML text. frames: `Step.to_json()` rows plus 'smoothed' per recognizer; states: name → (pos, neg)."""
    t0 = frames[0]["t"] if frames else 0.0
    t1 = frames[-1]["t"] if frames else 1.0
    span = max(t1 - t0, 1e-9)
    plot_w = WIDTH - PAD_L - PAD_R

    def x(t: float) -> float:
        return PAD_L + (t - t0) / span * plot_w

    panels = []
    y0, h = PAD_T, PANEL_H - PAD_T - BAND_H - 18

    def y(p: float) -> float:
        return y0 + (1 - p) * h

    for name, (pos, neg) in states.items():
        parts = [
            f'<text x="4" y="14" class="name">{html.escape(name)}: {html.escape(pos)} (p=1) / '
            f"{html.escape(neg)} (p=0)</text>",
            f'<rect x="{PAD_L}" y="{y0}" width="{plot_w}" height="{h}" class="frame"/>',
        ]
        for tick in _ticks(span):
            parts.append(
                f'<text x="{x(t0 + tick):.1f}" y="{PANEL_H - 2}" class="tick" text-anchor="middle">{tick:g} s</text>'
            )
        for p in (0.0, 0.5, 1.0):
            parts.append(
                f'<text x="{PAD_L - 6}" y="{y(p) + 4:.1f}" class="tick" text-anchor="end">{p:g}</text>'
            )
        rows = [(f["t"], f["recognizers"][name]) for f in frames if name in f["recognizers"]]
        dots, line = [], []
        for t, r in _thin(rows):
            if r.get("p") is not None:
                cls = "unsure" if r.get("unsure") else "dot"
                dots.append(f'<circle cx="{x(t):.1f}" cy="{y(r["p"]):.1f}" r="1.6" class="{cls}"/>')
            if r.get("smoothed") is not None:
                line.append(f"{x(t):.1f},{y(r['smoothed']):.1f}")
        parts += dots
        if line:
            parts.append(f'<polyline points="{" ".join(line)}" class="smooth"/>')
        # the tracked state as a band: one rectangle per run of equal state
        band_y = y0 + h + 6
        runs: list[tuple[float, float, str | None]] = []
        for t, r in rows:
            s = r.get("state")
            if runs and runs[-1][2] == s:
                runs[-1] = (runs[-1][0], t, s)
            else:
                if runs:
                    runs[-1] = (runs[-1][0], t, runs[-1][2])
                runs.append((t, t, s))
        for a, b, s in runs:
            key = "positive" if s == pos else "negative" if s == neg else None
            w = max(x(b) - x(a), 1.0)
            label = html.escape(s or "not settled")
            parts.append(
                f'<rect x="{x(a):.1f}" y="{band_y}" width="{w:.1f}" height="{BAND_H}" fill="{COLOURS[key]}">'
                f"<title>{label}: {a - t0:.2f}–{b - t0:.2f} s</title></rect>"
            )
        for ev in events:
            if ev["recognizer"] != name:
                continue
            ex = x(ev["t"])
            parts.append(
                f'<line x1="{ex:.1f}" x2="{ex:.1f}" y1="{y0}" y2="{band_y + BAND_H}" class="event">'
                f"<title>→ {html.escape(ev['state'])} at {ev['t'] - t0:.3f} s (frame {ev['frame']}), "
                f"confirmed at frame {ev['confirmed_frame']}</title></line>"
            )
            parts.append(
                f'<text x="{ex + 3:.1f}" y="{y0 + 11}" class="evtext">{html.escape(ev["state"])}</text>'
            )
        panels.append(
            f'<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{PANEL_H}" '
            f'viewBox="0 0 {WIDTH} {PANEL_H}" data-recognizer="{html.escape(name)}">{"".join(parts)}</svg>'
        )
    n_ev = sum(1 for e in events if e.get("change"))
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>
body {{ font: 13px system-ui, sans-serif; margin: 16px; color: #222; }}
svg {{ display: block; margin-bottom: 8px; }}
.name {{ font-weight: 600; font-size: 13px; }} .tick {{ font-size: 10px; fill: #666; }}
.frame {{ fill: #fafafa; stroke: #ddd; }} .dot {{ fill: #555; }} .unsure {{ fill: #e9c46a; }}
.smooth {{ fill: none; stroke: #264653; stroke-width: 1.5; }}
.event {{ stroke: #d62828; stroke-width: 1.5; }} .evtext {{ font-size: 11px; fill: #d62828; }}
</style></head><body>
<h1 style="font-size:16px">{html.escape(title)}</h1>
<p>{len(frames)} frames over {span if frames else 0:.2f} s, {n_ev} state changes. Dots: each frame's p (yellow:
unsure); line: the smoothed p; band: the tracked state as known at each frame; red lines: events at the first frame of the new state.</p>
{"".join(panels)}
</body></html>
"""


def write(path: str | Path, *args: Any, **kwargs: Any) -> Path:
    """Render and write atomically."""
    path = Path(path)
    write_text_atomic(path, render(*args, **kwargs))
    return path
