"""The grid of thumbnails: which images, in which order, and the HTML tiles the page shim makes clickable.

Plain functions (no viser), so sorting, filtering and the tiles are tested without a browser. A tile is a
`<div data-studio-tile="FILE">` (studio.app.viser_patches' page shim turns a click on it into "pick|MODE|FILE"):
framed in its label's colour (dashed for D_eval), ringed in blue when selected and in yellow under the Label
tab's cursor, captioned with its label, split and — once a run was evaluated — the OPT recognizer's p and verdict.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from studio.project import ImageEntry

GRID_SORTS = (
    "upload order",
    "label",
    "split",
    "p, low first",
    "p, high first",
    "least sure first (p near 0.5)",
    "wrong first",
)
GRID_FILTERS = ("all", "unlabelled", "positive", "negative", "opt", "eval", "wrong", "unsure")
#: Tiles drawn at most (each carries its thumbnail): filter or sort to reach the others.
MAX_TILES = 240
LABEL_CSS = {1: "#2e9e54", -1: "#c93c3c", None: "#8a8a8a"}
SELECTED_CSS = "#2860dc"
CURSOR_CSS = "#ffc800"


@dataclass
class Verdicts:
    """The latest evaluated run's OPT recognizer on every image, labelled or not: p (None: not calibrated) and
    verdict."""

    p: dict[str, float | None] = field(default_factory=dict)
    verdict: dict[str, int] = field(default_factory=dict)  # ±1, 0: unsure (K states: 0 … K − 1, −1: unsure)
    unsure_mark: int = 0  # −1 for a project of K > 2 states (model_work.Results.unsure_mark)

    def wrong(self, entry: ImageEntry) -> bool:
        v = self.verdict.get(entry.file)
        return entry.label is not None and v is not None and v != self.unsure_mark and v != entry.label

    def unsure(self, entry: ImageEntry) -> bool:
        return self.verdict.get(entry.file) == self.unsure_mark


#: A filter on one state, as the grid's "Only" dropdown offers it: "labelled open", "labelled red", …
STATE_FILTER = "labelled "


def grid_filters(states: Iterable[tuple[Any, str]]) -> tuple[str, ...]:
    """The "Only" dropdown's options for a project's states ((label, name) in order, studio.app.state_keys):
    every state by its name — one filter per state, K of them — beside the others (no "positive" / "negative")."""
    return ("all", "unlabelled", *(STATE_FILTER + name for _, name in states), *GRID_FILTERS[4:])


def _keep(
    entry: ImageEntry,
    flt: str,
    verdicts: Verdicts,
    k_states: bool = False,
    states: Iterable[tuple[Any, str]] = (),
) -> bool:
    if flt.startswith(STATE_FILTER):
        return any(entry.label == label for label, name in states if STATE_FILTER + name == flt)
    first, second = (0, 1) if k_states else (1, -1)  # K states: "positive" / "negative" are states 1 and 2
    return {
        "all": True,
        "unlabelled": entry.label is None,
        "positive": entry.label == first,
        "negative": entry.label == second,
        "opt": entry.split == "opt",
        "eval": entry.split == "eval",
        "wrong": verdicts.wrong(entry),
        "unsure": verdicts.unsure(entry),
    }[flt]


def arrange(
    images: Iterable[ImageEntry],
    sort: str,
    flt: str,
    verdicts: Verdicts,
    k_states: bool = False,
    states: Iterable[tuple[Any, str]] = (),
) -> list[ImageEntry]:
    """The images the grid shows, in its order (ValueError for an unknown sort or filter). `k_states`: the
    labels are state indices 0 … K − 1 (a project of K > 2 states), not ±1. `states`: the project's (label,
    name) pairs, for the filters "labelled NAME" (grid_filters)."""
    states = list(states)
    if sort not in GRID_SORTS:
        raise ValueError(f"unknown sort {sort!r}: one of {', '.join(GRID_SORTS)}")
    if flt not in GRID_FILTERS and flt not in grid_filters(states):
        raise ValueError(f"unknown filter {flt!r}: one of {', '.join(grid_filters(states))}")
    shown = [e for e in images if _keep(e, flt, verdicts, k_states, states)]
    rank = (lambda label: label) if k_states else {1: 0, -1: 1}.__getitem__
    order = {e.file: k for k, e in enumerate(shown)}

    def p(e: ImageEntry) -> float:  # images without a p go last
        value = verdicts.p.get(e.file)
        return 2.0 if value is None else value

    key = {
        "upload order": lambda e: order[e.file],
        "label": lambda e: (e.label is None, 0 if e.label is None else rank(e.label), order[e.file]),
        "split": lambda e: (e.split != "opt", order[e.file]),
        "p, low first": lambda e: (p(e), order[e.file]),
        "p, high first": lambda e: (-p(e) if p(e) <= 1 else 1.0, order[e.file]),
        "least sure first (p near 0.5)": lambda e: (abs(p(e) - 0.5), order[e.file]),
        "wrong first": lambda e: (not verdicts.wrong(e), not verdicts.unsure(e), order[e.file]),
    }[sort]
    return sorted(shown, key=key)


def data_uri(rgb: np.ndarray, quality: int = 85) -> str:
    """An RGB picture as a JPEG data URI (a tile's or the big image's <img>)."""
    import cv2

    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("could not encode the picture as JPEG")
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def caption(entry: ImageEntry, names: dict[int | None, str], verdicts: Verdicts) -> str:
    """ "open · D_opt · p 0.91 ✓" — the label, the split, and the run's p and verdict when there is one."""
    parts = [names[entry.label], f"D_{entry.split}"]
    p, v = verdicts.p.get(entry.file), verdicts.verdict.get(entry.file)
    if p is not None:
        parts.append(f"p {p:.2f}")
    if v is not None:
        if v == verdicts.unsure_mark:
            parts.append("unsure")
        elif entry.label is None:  # an unlabelled image: what the recognizer says, nothing to be right about
            parts.append(f"says {names[v]}")
        else:
            parts.append("✗ wrong" if verdicts.wrong(entry) else "✓")
    return " · ".join(parts)


def tile(
    entry: ImageEntry,
    uri: str | None,
    text: str,
    *,
    size: int,
    selected: bool = False,
    here: bool = False,
    color: str | None = None,
) -> str:
    """One tile's HTML: the thumbnail in its label's frame (dashed for D_eval), its caption under it. `color`:
    the frame's colour (a K-state project's state colour, studio.app.state_keys); default the binary label's."""
    frame = "dashed" if entry.split == "eval" else "solid"
    ring = SELECTED_CSS if selected else CURSOR_CSS if here else "transparent"
    picture = (
        f'<img src="{uri}" alt="" style="max-width:100%;max-height:100%;display:block;margin:auto">'
        if uri
        else '<span style="color:#888">cannot show</span>'
    )
    name = html.escape(entry.file, quote=True)
    return (
        f'<div data-studio-tile="{name}" title="{name}" data-selected="{str(selected).lower()}" '
        f'style="width:{size}px;padding:3px;border-radius:6px;background:{ring};box-sizing:content-box">'
        f'<div style="border:4px {frame} {color or LABEL_CSS[entry.label]};border-radius:4px;background:#f4f4f4;'
        f'height:{size - 8}px;display:flex;align-items:center;overflow:hidden">{picture}</div>'
        f'<div style="font-size:11px;line-height:1.25;overflow:hidden;white-space:nowrap;text-overflow:ellipsis">'
        f"{'☑ ' if selected else ''}{html.escape(text)}</div></div>"
    )


def grid(tiles: list[str], more: int = 0) -> str:
    """The tiles wrapped to the panel's width; `more` tiles not drawn are said."""
    tail = (
        f'<div style="font-size:12px;color:#666">… and {more} more: filter or sort to see them</div>'
        if more
        else ""
    )
    return (
        f'<div data-studio-grid="" style="display:flex;flex-wrap:wrap;gap:6px">{"".join(tiles)}</div>{tail}'
    )
