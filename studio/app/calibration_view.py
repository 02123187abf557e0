"""The Results tab's calibration charts: a reliability diagram and a risk–coverage curve (uPlot), with the
recognizer's unsure band marked, from the evaluation's calibrated p (studio.tuning.evaluate.SettingCalibration).

D_eval is shown when the project has one (p from the calibration fitted on D_opt's out-of-fold margins, applied
to the full run's weights); otherwise the out-of-fold p on D_opt itself, which is what the band was chosen on.
uPlot draws one x per row, so the band's edges and the chosen coverage are added as x values of their own.

K states: both charts read the top state's probability — the reliability of "the top state is the true one", and
the error among the answered as the top probability falls — because that is what the recognizer's unsure band is
chosen on (studio.states.choose_k_band: unsure where top − ½ ≤ the half-width). One-vs-rest curves per state
would show K charts for a band none of them decides.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import viser

from studio import decision as dec
from studio.tuning import metrics

EPS = 1e-6
RELIABILITY_SERIES = (
    viser.uplot.Series(label="p"),
    viser.uplot.Series(label="ideal", stroke="#999999", width=1, dash=(4, 4)),
    viser.uplot.Series(label="observed share positive", stroke="#1c64c8", width=2),
    viser.uplot.Series(label="unsure band", stroke="#d08a00", fill="rgba(208,138,0,0.15)", width=1),
)
#: K states: the observed line is the share where the top state is right (labels +1 right, −1 wrong).
K_RELIABILITY_SERIES = (
    viser.uplot.Series(label="top state's p"),
    RELIABILITY_SERIES[1],
    viser.uplot.Series(label="observed share right", stroke="#1c64c8", width=2),
    RELIABILITY_SERIES[3],
)
RELIABILITY_TITLE = "Reliability: calibrated p against the share positive"
K_RELIABILITY_TITLE = "Reliability: the top state's p against the share where it is right"
RISK_SERIES = (
    viser.uplot.Series(label="coverage"),
    viser.uplot.Series(label="error among answered", stroke="#c93c3c", width=2),
    viser.uplot.Series(label="target error", stroke="#999999", width=1, dash=(4, 4)),
    viser.uplot.Series(label="chosen band", stroke="#d08a00", width=2),
)
#: Width over height of each chart: both fit one screen beside each other's caption (about 450 px tall at 1280).
ASPECT = 2.8
UNIT = {
    "x": viser.uplot.Scale(time=False, auto=False, range=(0.0, 1.0)),
    "y": viser.uplot.Scale(auto=False, range=(0.0, 1.0)),
}


def source(
    calibration: dict[str, Any], setting: str
) -> tuple[np.ndarray, np.ndarray, float, str, bool] | None:
    """(p, labels, band half-width, which images, K states?) for one setting of Evaluation.calibration, or None.
    K states: p is the top state's probability and labels are +1 where it is the true state, −1 where not."""
    block = calibration.get(setting)
    if not block:
        return None
    h = float(block["abstain"]["half_width"])
    part, which = (
        ("eval", "D_eval")
        if block["eval"].get("p") is not None and len(block["eval"]["p"])
        else (
            "oof",
            "D_opt out-of-fold",
        )
    )
    raw = np.asarray(block[part]["p"], dtype=np.float64)
    return (*_top(raw, block[part]["labels"]), h, which, raw.ndim == 2)


def _top(p: Any, labels: Any) -> tuple[np.ndarray, np.ndarray]:
    """Binary p and ±1 labels as they are. K states ((N, K) probabilities, state indices): the top state's
    probability and +1 where that state is the true one, −1 where not — the band is on the top probability
    (studio.states.choose_k_band), so the charts read the same way: reliability of "the top state is right"."""
    pv, y = np.asarray(p, dtype=np.float64), np.asarray(labels)
    if pv.ndim != 2:
        return pv, y
    filled = np.where(np.isfinite(pv), pv, -np.inf)
    top = np.where(np.isfinite(pv).any(axis=1), filled.max(axis=1), np.nan)
    return top, np.where(filled.argmax(axis=1) == y, 1, -1)


def reliability_series(
    p: np.ndarray, labels: np.ndarray, half_width: float, top: bool = False
) -> tuple[np.ndarray, ...]:
    """(x, ideal, observed, band): observed share positive (`top`: share right) per non-empty bin at the bin's
    mean p, interpolated at the band's edges; band is 1 where a p is unsure and 0 elsewhere, so it draws as a
    shaded block: |p − 0.5| ≤ half_width, or (`top`, K states) top p − 0.5 ≤ half_width."""
    mean_p, share, _ = metrics.reliability(p, labels)
    lo, hi = (0.0 if top else 0.5 - half_width), 0.5 + half_width
    x = np.unique(np.concatenate([[0.0, 1.0, lo - EPS, lo, hi, hi + EPS], mean_p]).clip(0.0, 1.0))
    observed = np.interp(x, mean_p, share) if mean_p.size else np.zeros_like(x)
    band = ((x >= lo) & (x <= hi)).astype(np.float64)
    return x, x.copy(), observed, band


def _risk_top(p: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """K states' risk–coverage: answered highest top p first, wrong where the top state is not the true one (the
    binary curve's "p > ½ says positive" would count a right top state of p 0.4 as wrong)."""
    pv, y = np.asarray(p, dtype=np.float64), np.asarray(labels)
    ok = np.isfinite(pv)
    pv, y = pv[ok], y[ok]
    wrong = (y < 0)[np.argsort(-pv, kind="stable")]
    k = np.arange(1, pv.size + 1)
    return k / max(pv.size, 1), np.cumsum(wrong) / k


def risk_series(
    p: np.ndarray, labels: np.ndarray, half_width: float, target: float, top: bool = False
) -> tuple[np.ndarray, ...]:
    """(coverage, error, target, chosen): the error among the answered images as more are answered, most
    confident first; `chosen` rises to 1 at the band's coverage (`top`: K states, read on the top p)."""
    pv = np.asarray(p, dtype=np.float64)
    cov, risk = _risk_top(pv, labels) if top else metrics.risk_coverage(pv, labels)
    conf = pv - 0.5 if top else np.abs(pv - 0.5)
    chosen_cov = float(np.mean(conf > half_width)) if len(pv) else 0.0
    x = np.unique(
        np.concatenate([[0.0], cov, [chosen_cov - EPS, chosen_cov, chosen_cov + EPS]]).clip(0.0, 1.0)
    )
    error = np.interp(x, cov, risk) if cov.size else np.zeros_like(x)
    chosen = (np.abs(x - chosen_cov) < EPS / 2).astype(np.float64)
    return x, error, np.full_like(x, target), chosen


class CalibrationCharts:
    """The two uPlot charts and their caption, in the Results tab's GUI."""

    def __init__(self, gui: Any):
        self.setting = gui.add_dropdown("Calibration of", ("OPT", "ONE", "ALL"), initial_value="OPT")
        self.caption = gui.add_markdown("")
        blank = (np.array([0.0, 1.0]),) + tuple(np.zeros(2) for _ in RELIABILITY_SERIES[1:])
        self.reliability = gui.add_uplot(
            blank, RELIABILITY_SERIES, title=RELIABILITY_TITLE,
            scales=UNIT, aspect=ASPECT, visible=False,
        )  # fmt: skip
        self.risk = gui.add_uplot(
            blank, RISK_SERIES, title="Risk–coverage: error among the answered images",
            scales=UNIT, aspect=ASPECT, visible=False,
        )  # fmt: skip
        self.calibration: dict[str, Any] = {}
        self.setting.on_update(lambda _e: self.draw())

    def show(self, calibration: dict[str, Any]) -> None:
        self.calibration = calibration or {}
        self.draw()

    def draw(self) -> None:
        src = source(self.calibration, self.setting.value.lower())
        if src is None:
            self.caption.content = "<small>No calibration: cross-validation was not possible.</small>"
            self.reliability.visible = self.risk.visible = False
            return
        p, labels, h, which, top = src
        block = self.calibration[self.setting.value.lower()]["abstain"]
        band = f"top state's p ≤ {0.5 + h:.3f}" if top else f"|p − 0.5| ≤ {h:.3f}"
        self.caption.content = (
            f"<small>{which}, {len(p)} images"
            + (", each read on its top state's p (is the top state the true one?)" if top else "")
            + f". Unsure band {band} (shaded; chosen on the out-of-fold "
            f"images): {dec.describe_band(dec.Abstain.from_json(block))}.</small>"
        )
        self.reliability.title = K_RELIABILITY_TITLE if top else RELIABILITY_TITLE
        self.reliability.series = K_RELIABILITY_SERIES if top else RELIABILITY_SERIES
        self.reliability.data = reliability_series(p, labels, h, top)
        self.risk.data = risk_series(p, labels, h, float(block["target_error"]), top)
        self.reliability.visible = self.risk.visible = True
