"""Plotly figures of a continuous project's clips: the weighted similarity over time with its fitted sigmoid, and the
clip's frames as thumbnails under the time axis (no viser here: the panels hand the figures to gui.add_plotly).

Plotly's hover cannot show an image, so each frame's thumbnail sits under its own point (a layout image at the
point's time) and the point's hover names its frame; the Clips tab's frame slider shows the chosen frame large
and rings its point.
"""

from __future__ import annotations

import base64
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import plotly.graph_objects as go

from studio import imageio
from studio.tuning.continuous import fit_one, normalise, sigmoid

CURVE, FIT, HALF, LABEL, DONE = "#1c64c8", "#d62728", "#d62728", "#2e9e54", "#9467bd"
#: the share of the figure's height under the plot that the thumbnails take
STRIP = 0.26
DONE_LEVEL = 0.9


def weighted(sims: np.ndarray, polarity: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """s(t) = Σ p_i w_i s_i(t) / Σ w_i (docs/continuous.md, step 1)."""
    w = np.asarray(weights, dtype=np.float64)
    return (np.asarray(sims, dtype=np.float64) * polarity) @ w / max(float(w.sum()), 1e-12)


def fitted(times: np.ndarray, curve: np.ndarray) -> dict[str, Any]:
    """The normalised curve, its fitted sigmoid (c + d·sigmoid, as the method fits), the fit's error and halfway s."""
    t = np.asarray(times, dtype=np.float64)
    x, flat = normalise(np.asarray(curve, dtype=np.float64)[None])
    tau = (t - t[0]) / max(t[-1] - t[0], 1e-12)
    out: dict[str, Any] = {"curve": x[0].tolist(), "fitted": None, "halfway": None, "error": None}
    if flat[0]:
        return out
    fit = fit_one(x[0], tau)
    f = sigmoid(tau, fit.k, fit.t0)
    design = np.stack([np.ones_like(f), f], axis=1)
    coef, *_ = np.linalg.lstsq(design, x[0], rcond=None)
    out["fitted"] = (design @ coef).tolist()
    out["halfway"] = float(t[0] + fit.t0 * (t[-1] - t[0]))
    out["error"] = float(fit.error)
    return out


def done_time(times: Sequence[float], fit: Sequence[float] | None, level: float = DONE_LEVEL) -> float | None:
    """When the fitted curve (normalised units) first reaches `level`, interpolated between frames; None if never."""
    if not fit:
        return None
    t, f = np.asarray(times, dtype=np.float64), np.asarray(fit, dtype=np.float64)
    above = np.nonzero(f >= level)[0]
    if not above.size:
        return None
    i = int(above[0])
    if i == 0:
        return float(t[0])
    return float(t[i - 1] + (level - f[i - 1]) * (t[i] - t[i - 1]) / max(f[i] - f[i - 1], 1e-12))


def _png_uri(rgb: np.ndarray) -> str:
    return "data:image/png;base64," + base64.b64encode(imageio.encode_png(rgb)).decode("ascii")


def _vline(fig: go.Figure, t: float | None, colour: str, text: str, dash: str = "solid") -> None:
    if t is None or not math.isfinite(t):
        return
    fig.add_shape(type="line", x0=t, x1=t, y0=0, y1=1, yref="y domain", line={"color": colour, "dash": dash})
    fig.add_annotation(x=t, y=1.0, yref="y domain", text=text, showarrow=False, yanchor="bottom",
                       font={"color": colour, "size": 10})  # fmt: skip


def clip_figure(
    name: str,
    times: Sequence[float],
    curve: Sequence[float],
    fit: Sequence[float] | None,
    *,
    halfway: float | None = None,
    labelled: float | None = None,
    labelled_done: float | None = None,
    thumbs: Sequence[np.ndarray] = (),
    selected: int | None = None,
    title: str = "",
) -> go.Figure:
    """One clip: the normalised weighted similarity (points, hover: frame and time), the fitted sigmoid, the fitted
    halfway and done times against the labelled ones, and the frames' thumbnails under the time axis."""
    t = [float(v) for v in times]
    fig = go.Figure()
    fig.add_trace(
        go.Scatter(
            x=t,
            y=list(curve),
            mode="lines+markers",
            name="weighted similarity (normalised)",
            line={"color": CURVE},
            customdata=list(range(len(t))),
            hovertemplate="frame %{customdata} · t = %{x:.2f} s · %{y:.3f}<extra></extra>",
        )
    )
    if fit:
        fig.add_trace(go.Scatter(x=t, y=list(fit), mode="lines", name="fitted sigmoid",
                                 line={"color": FIT, "dash": "dash"}, hoverinfo="skip"))  # fmt: skip
    if selected is not None and 0 <= selected < len(t):
        fig.add_trace(go.Scatter(x=[t[selected]], y=[curve[selected]], mode="markers", name=f"frame {selected}",
                                 marker={"size": 14, "color": "rgba(0,0,0,0)", "line": {"color": "#000", "width": 2}},
                                 hoverinfo="skip"))  # fmt: skip
    _vline(fig, halfway, HALF, "halfway (fit)")
    _vline(fig, labelled, LABEL, "halfway (labelled)", "dot")
    _vline(fig, done_time(t, fit), DONE, "done (fit)")
    _vline(fig, labelled_done, LABEL, "done (labelled)", "dashdot")
    has_strip = bool(thumbs) and len(thumbs) == len(t)
    if has_strip:
        span = (t[-1] - t[0]) / max(len(t) - 1, 1) if len(t) > 1 else 1.0
        for i, (ti, th) in enumerate(zip(t, thumbs, strict=True)):
            fig.add_layout_image(
                source=_png_uri(th), name=f"frame {i}", xref="x", yref="paper", x=ti, y=-0.1,
                sizex=span * 0.95, sizey=STRIP, xanchor="center", yanchor="top", sizing="contain", layer="above",
            )  # fmt: skip
    fig.update_layout(
        title={"text": title or name, "font": {"size": 13}},
        margin={"l": 40, "r": 10, "t": 40, "b": 20 + (170 if has_strip else 30)},
        height=420 if has_strip else 300,
        xaxis={
            "ticksuffix": " s",
            "range": [t[0] - 0.05 * (t[-1] - t[0] or 1), t[-1] + 0.05 * (t[-1] - t[0] or 1)],
        },
        yaxis={"title": "progress", "range": [-0.1, 1.15]},
        legend={"orientation": "h", "y": -0.02 - (STRIP + 0.15 if has_strip else 0.15)},
        hovermode="closest",
    )
    return fig


def run_curve_figure(row: Mapping[str, Any], labelled_done: float | None = None) -> go.Figure:
    """A clip of a saved run (run['curves'][split], studio.tuning.continuous.curves) as a figure."""
    return clip_figure(
        str(row["name"]),
        row["times"],
        row["curve"],
        row.get("fitted"),
        halfway=row.get("halfway"),
        labelled=row.get("labelled"),
        labelled_done=labelled_done,
    )
