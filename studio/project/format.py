"""The two files of a project folder as data: the field formats of `project.json` and `labels.json`, their checks
and the error that names the field. No file moves here (studio.project does those); this half only reads and checks.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from studio.augment import ORDERS
from studio.bounded import read_capped

FORMAT = "state-studio-project"
VERSION = 1
SPLITS = ("opt", "eval")
KINDS = ("vqa", "itr")

#: The paper's best ITR model: the ImageBind counterpart its robot used (../shared/MODELS.md). 3.9 GB and about 2 s
#: per image copy on a laptop CPU, so it is a choice for the GPU, not the default.
PAPER_BEST_MODEL = "openclip:ViT-H-14/laion2b_s32b_b79k"
#: What new projects and the demo start with: small (~400 MB) and quick on a laptop CPU, so the first "Score" is a
#: short download and seconds of scoring. Switch to PAPER_BEST_MODEL for the paper's figures.
DEFAULT_MODEL = "openclip:MobileCLIP2-S2/dfndr2b"

DEFAULT_SETTINGS: dict[str, Any] = {
    "n_rand": 5,  # RGB-shifted copies per image
    "max_shift": 0.1,  # RGBShift range on the 0..1 scale
    # the model's resize once, then the copies (studio.augment.ORDERS); "shift-then-resize" is the paper's order
    "augment_order": "resize-then-shift",
    "opt_per_state": 10,  # images per state in D_opt, as in the paper
    "seed": 0,
}
#: The order `create_project` writes into a new project: its copies cost the robot a tenth of resize-then-shift's
#: resize (studio.augment). A project file without `augment_order` keeps DEFAULT_SETTINGS' order, the one it was
#: scored and tuned in, so no existing project changes its pixels.
NEW_PROJECT_ORDER = "reduce-resize-then-shift"


class ProjectError(ValueError):
    """A project folder or file that cannot be used; the message names the field and how to fix it."""


@dataclass
class ImageEntry:
    file: str  # relative to <project>/images
    label: int | None = (
        None  # +1 positive, -1 negative, None unlabelled; K > 2 states: the state's index 0 … K − 1
    )
    split: str = "opt"  # "opt" or "eval"


# --- validation helpers -----------------------------------------------------------------------------------------


def _check_kind(kind: str) -> None:
    if kind not in KINDS:
        raise ProjectError(f"unknown task kind {kind!r}: use 'vqa' or 'itr'")


def _check_label(label: Any, file: str, n_states: int = 2) -> int | None:
    """Binary: +1, −1 or None; K > 2 states: a state index 0 … K − 1 or None."""
    if n_states > 2:
        if label is None or (
            isinstance(label, int) and not isinstance(label, bool) and 0 <= label < n_states
        ):
            return label
        raise ProjectError(
            f"image {file!r}: label must be a state index 0 … {n_states - 1} or None, not {label!r}"
        )
    if label not in (1, -1, None):
        raise ProjectError(f"image {file!r}: label must be +1, -1 or None, not {label!r}")
    return label


def _check_split(split: Any, file: str) -> str:
    if split not in SPLITS:
        raise ProjectError(f"image {file!r}: split must be 'opt' or 'eval', not {split!r}")
    return split


def _field(data: dict, key: str, kind: type | tuple[type, ...], where: str, hint: str) -> Any:
    if key not in data:
        raise ProjectError(f"{where}: missing field '{key}' — {hint}")
    value = data[key]
    if not isinstance(value, kind):
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise ProjectError(f"{where}: field '{key}' must be {names}, not {type(value).__name__} — {hint}")
    return value


def _string_list(data: dict, key: str, where: str) -> list[str]:
    value = _field(data, key, list, where, 'a list of template strings, e.g. ["Is the door [open, closed]?"]')
    for i, v in enumerate(value):
        if not isinstance(v, str):
            raise ProjectError(f"{where}: {key}[{i}] must be a string, not {type(v).__name__}")
    return list(value)


def _extras(data: dict, kind: str, where: str, states: list[str] | None = None) -> list[tuple[str, Any]]:
    items = data.get(kind, [])
    if states is not None:  # K > 2 states: each extra prompt names its state
        out: list[tuple[str, Any]] = []
        for i, item in enumerate(items if isinstance(items, list) else [None]):
            if (
                not isinstance(item, dict)
                or not isinstance(item.get("text"), str)
                or item.get("state") not in states
            ):
                raise ProjectError(
                    f"{where}: extra_prompts.{kind}[{i}] must be {{'text': a string, 'state': one of "
                    f"{', '.join(states)}}}, not {item!r}"
                )
            out.append((item["text"], item["state"]))
        return out
    if not isinstance(items, list):
        raise ProjectError(
            f"{where}: extra_prompts.{kind} must be a list of {{'text': ..., 'polarity': 1 or -1}}"
        )
    out = []
    for i, item in enumerate(items):
        if (
            not isinstance(item, dict)
            or not isinstance(item.get("text"), str)
            or item.get("polarity") not in (1, -1)
        ):
            raise ProjectError(
                f"{where}: extra_prompts.{kind}[{i}] must be {{'text': a string, 'polarity': 1 or -1}}, not {item!r}"
            )
        out.append((item["text"], item["polarity"]))
    return out


def _parse_project_json(data: Any, where: str) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise ProjectError(f"{where}: must hold a JSON object")
    try:  # a lone surrogate (\\udcff spelled in the JSON) is no text: it could not be shown or saved
        json.dumps(data, ensure_ascii=False).encode("utf-8")
    except UnicodeEncodeError as err:
        bad = err.object[err.start : err.end].encode("utf-8", "backslashreplace").decode()
        raise ProjectError(
            f"{where}: holds {bad}, a lone surrogate that is not text; write the character itself"
        ) from None
    if data.get("format") != FORMAT:
        raise ProjectError(
            f"{where}: field 'format' must be {FORMAT!r}; is this a State Studio project file?"
        )
    if data.get("form") == "continuous":  # clips, not images: studio.project.clips reads it
        raise ProjectError(
            f"{where}: a continuous project (clips, not images): use `studio clips ...` with it, or open it "
            "in the app with `studio serve` on its folder"
        )
    version = data.get("version")
    if version != VERSION:
        raise ProjectError(
            f"{where}: project version {version!r} is not supported (this studio reads {VERSION})"
        )
    states = _field(
        data,
        "states",
        (dict, list),
        where,
        'e.g. {"positive": "open", "negative": "closed"} or ["red", "yellow", "green"]',
    )
    more: list[str] = []
    if isinstance(states, list):  # K ≥ 3 named states, in order
        names = check_state_names(states, where)
        if len(names) < 3:
            raise ProjectError(
                f'{where}: two states are written {{"positive": ..., "negative": ...}}; a list names three or more'
            )
        states, more = {"positive": names[0], "negative": names[1]}, names[2:]
    for key in ("positive", "negative"):
        if not isinstance(states.get(key), str) or not states[key].strip():
            raise ProjectError(f"{where}: states.{key} must be a non-empty state name, e.g. 'open'")
    if states["positive"].strip() == states["negative"].strip():
        raise ProjectError(f"{where}: the two states must differ (both are {states['positive']!r})")
    names_k = [states["positive"].strip(), states["negative"].strip(), *more] if more else None
    templates = _field(data, "templates", dict, where, 'e.g. {"vqa": [...], "itr": [...]}')
    extras = data.get("extra_prompts", {})
    if not isinstance(extras, dict):
        raise ProjectError(f"{where}: field 'extra_prompts' must be an object {{'vqa': [...], 'itr': [...]}}")
    settings = data.get("settings", {})
    if not isinstance(settings, dict):
        raise ProjectError(f"{where}: field 'settings' must be an object")
    model = data.get("model", DEFAULT_MODEL)
    if not isinstance(model, str) or not model:
        raise ProjectError(f"{where}: field 'model' must be a model spec string, e.g. {DEFAULT_MODEL!r}")
    merged = dict(DEFAULT_SETTINGS)
    merged.update(settings)
    for key in ("n_rand", "opt_per_state", "seed"):
        if not isinstance(merged[key], int) or isinstance(merged[key], bool) or merged[key] < 0:
            raise ProjectError(f"{where}: settings.{key} must be a non-negative integer, not {merged[key]!r}")
    if merged["n_rand"] < 1:
        raise ProjectError(f"{where}: settings.n_rand must be at least 1")
    shift = merged["max_shift"]
    if not isinstance(shift, (int, float)) or isinstance(shift, bool) or not 0 <= shift <= 1:
        raise ProjectError(f"{where}: settings.max_shift must be a number in [0, 1]")
    if merged["augment_order"] not in ORDERS:
        raise ProjectError(
            f"{where}: settings.augment_order must be one of {', '.join(map(repr, ORDERS))}, "
            f"not {merged['augment_order']!r}"
        )
    return {
        "name": str(data.get("name") or ""),
        "positive": states["positive"].strip(),
        "negative": states["negative"].strip(),
        "vqa_templates": _string_list(templates, "vqa", f"{where}: templates"),
        "itr_templates": _string_list(templates, "itr", f"{where}: templates"),
        "extra_vqa": _extras(extras, "vqa", where, names_k),
        "extra_itr": _extras(extras, "itr", where, names_k),
        "more_states": more,
        "model": model,
        "settings": merged,
    }


def check_state_names(names: Any, where: str = "states") -> list[str]:
    """At least two distinct non-empty names without commas (the CLI's --states separator)."""
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ProjectError(f"{where}: the states must be a list of names, not {names!r}")
    out = [n.strip() for n in names]
    if len(out) < 2 or any(not n or "," in n for n in out):
        raise ProjectError(f"{where}: need at least two non-empty state names without commas, got {names!r}")
    if len({n.casefold() for n in out}) < len(out):
        raise ProjectError(f"{where}: the states must differ, got {names!r}")
    if len(out) > 127:
        raise ProjectError(f"{where}: at most 127 states, got {len(out)}")
    return out


def _parse_labels(data: Any, where: str, states: list[str] | None = None) -> list[ImageEntry]:
    """labels.json; `states` (K > 2): labels are state names, read as their indices."""
    if not isinstance(data, dict) or not isinstance(data.get("images"), list):
        raise ProjectError(f"{where}: must be an object with a list 'images'")
    out, seen = [], set()
    for i, item in enumerate(data["images"]):
        if not isinstance(item, dict) or not isinstance(item.get("file"), str):
            raise ProjectError(f"{where}: images[{i}] needs a 'file' string")
        file = item["file"]
        if file in seen:
            raise ProjectError(f"{where}: images[{i}]: {file!r} is listed twice")
        seen.add(file)
        if os.path.basename(file) != file or file.startswith("."):
            raise ProjectError(f"{where}: images[{i}]: {file!r} must be a plain file name inside images/")
        label_name = item.get("label")
        if states is not None:
            if label_name is not None and label_name not in states:
                raise ProjectError(
                    f"{where}: images[{i}] ({file}): label must be one of {', '.join(states)} or null"
                )
        elif label_name not in ("positive", "negative", None):
            raise ProjectError(f"{where}: images[{i}] ({file}): label must be 'positive', 'negative' or null")
        split = item.get("split", "opt")
        if split not in SPLITS:
            raise ProjectError(f"{where}: images[{i}] ({file}): split must be 'opt' or 'eval', not {split!r}")
        if states is not None:
            out.append(ImageEntry(file, None if label_name is None else states.index(label_name), split))
            continue
        out.append(ImageEntry(file, {"positive": 1, "negative": -1, None: None}[label_name], split))
    return out


#: The largest project.json or labels.json read (5 000 images' labels take about 400 kB).
MAX_JSON_BYTES = 50_000_000


def _read_json(path: Path) -> Any:
    try:
        # checked on the opened file (a FIFO's open does not block, a link to /dev/zero is refused), read with a cap
        data = read_capped(path, MAX_JSON_BYTES, what="project file", error=ProjectError)
        return json.loads(data.decode("utf-8"))
    except RecursionError:
        raise ProjectError(f"{path}: the JSON is nested too deeply") from None
    except json.JSONDecodeError as err:
        raise ProjectError(
            f"{path}: not valid JSON (line {err.lineno}, column {err.colno}: {err.msg})"
        ) from None
    except UnicodeDecodeError as err:
        raise ProjectError(f"{path}: not UTF-8 text (byte {err.start}); save it as UTF-8 JSON") from None
    except OSError as err:
        raise ProjectError(f"{path}: cannot be read ({err.strerror or err})") from None
