"""Every GUI value a browser sends, checked against what the GUI offered, before any handler sees it.

viser 1.1.1 trusts the client: a GuiUpdateMessage may name any attribute of a handle's state (not only `value`),
and its value is cast with `type(current)(sent)` — `int(nan)` raises inside viser's event loop, a dropdown takes a
string it never offered (a model spec naming a file outside every allowed root), a slider takes 1e308. The page
viser serves only ever sends `{"value": X}`, with X one of the dropdown's options, a number the slider or field
allows, a string typed in a text field, a bool from a checkbox, `true` from a button. Anything else comes from a
hand-made client, so it is refused and logged (one line, never a traceback) and nothing else happens: the handle
keeps its value and no callback runs.

`refusal(handle, updates)` says why an update is refused (None: let it through); studio.app.viser_patches calls it
where viser dispatches the message (`guard_gui_updates`), before viser's own handler and every callback.

What the GUI offers, input by input:
- button: `true`, while the button is enabled and shown;
- checkbox: a bool; text: a str of at most MAX_TEXT_CHARS (MAX_TEXT_AREA_CHARS for a multi-line field);
- dropdown and button group: one of the options offered now;
- number: a finite int or float (an int for an int field), within min..max when set and within ±MAX_SAFE_NUMBER
  (the largest integer a browser's number holds exactly) otherwise, with at most `precision` decimals;
- slider: as a number, within min..max, on the step grid from min;
- multi-slider, vectors, colours: a list of such numbers of the right length; colours 0..255;
- anything else (an upload button, a progress bar, an input type added later): nothing through this message.
A disabled or hidden input accepts nothing: the page does not offer it.
"""

from __future__ import annotations

import logging
import math
import threading
from typing import Any

import viser

from studio.prompts import MAX_TEMPLATE_BYTES

log = logging.getLogger("studio.app.gui")

#: The longest single-line text accepted (a path: PATH_MAX is 4096 bytes), and the longest multi-line text (a
#: template set: twice its byte limit, so a set just over that limit gets the template error, not a silent refusal).
MAX_TEXT_CHARS = 4096
MAX_TEXT_AREA_CHARS = 2 * MAX_TEMPLATE_BYTES
#: 2**53: the largest integer a JavaScript number holds exactly; a number field without bounds offers no more.
MAX_SAFE_NUMBER = 2**53
#: How close to the step grid (in steps) and to `precision` decimals a float must be (the browser's rounding).
GRID_TOLERANCE = 1e-6

_SHOWN = 80  # characters of a refused value shown in the log line

_counts = {"refused": 0}
_counts_lock = threading.Lock()


def refused_count() -> int:
    """How many updates have been refused in this process (a signal tests wait on)."""
    with _counts_lock:
        return _counts["refused"]


def check(handle: Any, updates: Any) -> bool:
    """True to let `updates` through to viser; False (logged, counted) when it is refused."""
    why = refusal(handle, updates)
    if why is None:
        return True
    with _counts_lock:
        _counts["refused"] += 1
    label = getattr(handle, "label", None) or type(handle).__name__
    log.warning("refused a GUI value for %r: %s", label, why)
    return False


def refusal(handle: Any, updates: Any) -> str | None:
    """Why this update is not one the GUI offered (None when it is)."""
    if not isinstance(updates, dict) or set(updates) != {"value"}:
        keys = sorted(map(str, updates)) if isinstance(updates, dict) else type(updates).__name__
        return f"the page only ever sends a value, not {_shown(keys)}"
    if getattr(handle, "disabled", False) or not getattr(handle, "visible", True):
        return "the input is disabled or hidden"
    value = updates["value"]
    checker = _CHECKS.get(type(handle))
    if checker is None:
        return f"a {type(handle).__name__} takes no value from the page"
    return checker(handle, value)


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= _SHOWN else f"{text[:_SHOWN]}… ({len(text):,} characters)"


def _button(handle: Any, value: Any) -> str | None:
    return None if value is True else f"a button sends true, not {_shown(value)}"


def _checkbox(handle: Any, value: Any) -> str | None:
    return None if isinstance(value, bool) else f"a checkbox sends true or false, not {_shown(value)}"


def _text(handle: Any, value: Any) -> str | None:
    if not isinstance(value, str):
        return f"a text field sends a string, not {_shown(value)}"
    limit = MAX_TEXT_AREA_CHARS if getattr(handle, "multiline", False) else MAX_TEXT_CHARS
    if len(value) > limit:
        return f"{len(value):,} characters is over the limit of {limit:,} for this field"
    return None


def _option(handle: Any, value: Any) -> str | None:
    if not isinstance(value, str) or value not in tuple(handle.options):
        return f"{_shown(value)} is not one of the options offered"
    return None


def _number_problem(value: Any, *, whole: bool, low: float | None, high: float | None) -> str | None:
    """Why `value` is not a number the page could send for a field of this kind (None: it could)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return f"a number field sends a number, not {_shown(value)}"
    if isinstance(value, float) and not math.isfinite(value):
        return f"{value!r} is not a finite number"
    if whole and not float(value).is_integer():
        return f"{_shown(value)} is not a whole number"
    low = -MAX_SAFE_NUMBER if low is None else low
    high = MAX_SAFE_NUMBER if high is None else high
    if not low <= value <= high:
        return f"{_shown(value)} is outside {low:g}..{high:g}"
    return None


def _on_grid(value: float, origin: float, step: float | None) -> bool:
    if not step or step <= 0:
        return True
    k = (value - origin) / step
    return abs(k - round(k)) <= GRID_TOLERANCE


def _has_precision(value: float, precision: int | None) -> bool:
    if precision is None or isinstance(value, int):
        return True
    return abs(value - round(value, int(precision))) <= GRID_TOLERANCE * max(1.0, abs(value))


def _number(handle: Any, value: Any) -> str | None:
    whole = isinstance(handle.value, int) and not isinstance(handle.value, bool)
    why = _number_problem(value, whole=whole, low=handle.min, high=handle.max)
    if why is None and not _has_precision(value, handle.precision):
        why = f"{_shown(value)} has more decimals than the field's {handle.precision}"
    return why


def _slider(handle: Any, value: Any) -> str | None:
    whole = isinstance(handle.value, int) and not isinstance(handle.value, bool)
    why = _number_problem(value, whole=whole, low=handle.min, high=handle.max)
    if why is None and not _on_grid(value, handle.min, handle.step):
        why = f"{_shown(value)} is not on the slider's steps of {handle.step:g} from {handle.min:g}"
    return why


def _numbers(
    value: Any, length: int, *, whole: bool, low: Any = None, high: Any = None, step: float | None = None
) -> str | None:
    """A list of `length` numbers, each within its bound (a number or a per-component tuple) and on the grid."""
    if not isinstance(value, list | tuple) or len(value) != length:
        return f"expected a list of {length} numbers, not {_shown(value)}"
    for i, item in enumerate(value):
        lo = low[i] if isinstance(low, tuple | list) else low
        hi = high[i] if isinstance(high, tuple | list) else high
        why = _number_problem(item, whole=whole, low=lo, high=hi)
        if why is None and lo is not None and not _on_grid(item, lo, step):
            why = f"{_shown(item)} is not on the steps of {step:g}"
        if why is not None:
            return f"item {i + 1}: {why}"
    return None


def _multi_slider(handle: Any, value: Any) -> str | None:
    return _numbers(value, len(handle.value), whole=False, low=handle.min, high=handle.max, step=handle.step)


def _vector(handle: Any, value: Any) -> str | None:
    return _numbers(value, len(handle.value), whole=False, low=handle.min, high=handle.max)


def _colour(handle: Any, value: Any) -> str | None:
    return _numbers(value, len(handle.value), whole=True, low=0, high=255)


_CHECKS = {
    viser.GuiButtonHandle: _button,
    viser.GuiCheckboxHandle: _checkbox,
    viser.GuiTextHandle: _text,
    viser.GuiDropdownHandle: _option,
    viser.GuiButtonGroupHandle: _option,
    viser.GuiNumberHandle: _number,
    viser.GuiSliderHandle: _slider,
    viser.GuiMultiSliderHandle: _multi_slider,
    viser.GuiVector2Handle: _vector,
    viser.GuiVector3Handle: _vector,
    viser.GuiRgbHandle: _colour,
    viser.GuiRgbaHandle: _colour,
}
