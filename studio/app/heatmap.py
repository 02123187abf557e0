"""The Scores tab's heatmap: every image × every prompt, as the model scored them (no viser; tested directly).

Rows are images (grouped by label: positive, negative, unlabelled; a white rule between groups), columns are
prompts in prompt order. ITR shows the polarity-signed similarity p_i · b_ij (so a prompt that works is bright on
the positive rows and dark on the negative ones whatever its polarity); VQA shows s_ij, the share of valid answers
implying the positive state (grey where every answer was invalid). Colours are scaled per matrix.

`figure` draws it as a Plotly heatmap (viser's `gui.add_plotly`): images × prompts axes, a colour bar, and a hover
that names the image, the prompt and the score. The matrix is read from the cache in the scoring job itself, so the
job's final report only draws it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

CELL = 6  # px per image row and prompt column, at most
MAX_SIDE = 520


@dataclass
class Heatmap:
    rgb: np.ndarray
    caption: str
    matrix: np.ndarray  # rows in the order drawn
    rows: list[str]  # image ids in that order
    prompts: list[str] = field(default_factory=list)  # the prompts' texts, in column order
    what: str = "score"  # what the colour shows
    valid: np.ndarray | None = None  # False where there is no score (VQA: every answer invalid)
    row_labels: list[str] = field(default_factory=list)  # each row's label name


#: Height of the heatmap's plot: this many px per image row, within a screen.
ROW_PX, MIN_PLOT_PX, MAX_PLOT_PX = 14, 320, 760


def figure(h: Heatmap) -> Any:
    """The heatmap as a Plotly figure: images down, prompts across, a colour bar, a hover naming both."""
    import plotly.graph_objects as go

    n_rows, n_cols = h.matrix.shape
    z = np.where(h.valid if h.valid is not None else True, h.matrix, np.nan)
    columns = [
        f"#{j + 1}" for j in range(n_cols)
    ]  # prompt texts repeat (a pair's two states): numbered columns
    text = [[h.prompts[j] if j < len(h.prompts) else "" for j in range(n_cols)] for _ in range(n_rows)]
    labels = [
        [h.row_labels[i] if i < len(h.row_labels) else "" for _ in range(n_cols)] for i in range(n_rows)
    ]
    fig = go.Figure(
        go.Heatmap(
            z=z,
            x=columns,
            y=h.rows,
            customdata=np.dstack([np.array(text, dtype=object), np.array(labels, dtype=object)]),
            colorscale="Viridis",
            colorbar={"title": {"text": h.what.split(" (")[0], "side": "right"}},
            hovertemplate=(
                "image %{y} (%{customdata[1]})<br>prompt %{x}: %{customdata[0]}<br>score %{z:.3f}<extra></extra>"
            ),
            hoverongaps=False,
        )
    )
    fig.update_layout(
        margin={"l": 10, "r": 10, "t": 30, "b": 10},
        xaxis={"title": {"text": "prompt (column number; hover for its text)"}, "side": "top"},
        yaxis={"title": {"text": "image"}, "autorange": "reversed", "automargin": True},
        height=plot_height(n_rows),
    )
    return fig


def plot_height(n_rows: int) -> int:
    return int(min(MAX_PLOT_PX, max(MIN_PLOT_PX, 80 + ROW_PX * n_rows)))


def heatmap(project: Any, scorer: Any, cache: Any = None) -> Heatmap:
    from studio.scoring.scores import compute_scores

    prompts = project.prompts(scorer.kind)
    groups = [[e for e in project.images if e.label == lab] for lab in (1, -1, None)]
    entries = [e for g in groups for e in g]
    if not entries or not prompts:
        raise ValueError("nothing to show: the project needs images and prompts")
    settings = project.settings or {}
    scores = compute_scores(
        scorer,
        [(e.file, project.image_path(e)) for e in entries],
        prompts,
        cache,
        n_rand=int(settings.get("n_rand", 5)),
        max_shift=float(settings.get("max_shift", 0.1)),
    )
    if scorer.kind == "itr":
        m = np.asarray(scores.b) * np.array([p.polarity for p in prompts])[None, :]
        what = "polarity-signed cosine p·b"
        valid = np.ones_like(m, dtype=bool)
    else:
        m, valid = np.asarray(scores.s, dtype=float), np.asarray(scores.valid)
        what = "share of answers implying the positive state (grey: no valid answer)"
    rgb = render(m, valid, [len(g) for g in groups])
    caption = (
        f"{len(entries)} images (rows: {len(groups[0])} {project.positive}, {len(groups[1])} {project.negative}, "
        f"{len(groups[2])} unlabelled) × {len(prompts)} prompts (columns, in prompt order); colour: {what}, "
        f"from {m[valid].min():.3f} (dark) to {m[valid].max():.3f} (bright)"
    )
    names = {1: project.positive, -1: project.negative, None: "unlabelled"}
    return Heatmap(
        rgb,
        caption,
        m,
        [e.file for e in entries],
        [p.text for p in prompts],
        what,
        valid,
        [names[e.label] for e in entries],
    )


def render(m: np.ndarray, valid: np.ndarray, group_sizes: list[int]) -> np.ndarray:
    import cv2

    lo, hi = (float(m[valid].min()), float(m[valid].max())) if valid.any() else (0.0, 1.0)
    norm = np.zeros_like(m) if hi <= lo else (m - lo) / (hi - lo)
    img = cv2.applyColorMap((norm * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)[:, :, ::-1].copy()
    img[~valid] = 160
    n_v, n_q = m.shape
    cell = max(1, min(CELL, MAX_SIDE // max(n_v, n_q)))
    img = np.repeat(np.repeat(img, cell, axis=0), cell, axis=1)
    edge = 0
    for size in group_sizes[:-1]:
        edge += size * cell
        if 0 < edge < img.shape[0]:
            img[max(0, edge - 1) : edge + 1] = 255
    return img
