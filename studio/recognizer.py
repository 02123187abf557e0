"""The recognizer JSON: what leaves the studio for the robot.

One file holds everything prediction needs and everything a person needs to trust it: the model and the checksum
of its weights, the preprocessing and augmentation contract, the prompts with their tuned weights, the decision
rule, and a model card. For ITR the weighted prompts are folded into one direction d = Σ p_i w_i q_i / Σ w_i,
stored bit-exactly (little-endian float32, base64), so a robot runs only the image encoder and one dot product
per RGB-shifted copy, whatever the number of prompts.

This module stays importable without the studio's tuning extras (viser, deap, diskcache): the runtime loads and
validates through it. Building from a tuning run imports the tuning modules lazily.
"""

from __future__ import annotations

import base64
import datetime as _dt
import json
import math
import os
import re
import stat
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import studio
from studio import decision as dec
from studio.atomic import write_text_atomic
from studio.augment import ORDERS, RESIZE_FIRST, SHIFT_FIRST

SCHEMA_VERSION = 3
SCHEMA_PATH = Path(__file__).with_name("recognizer.schema.json")
KINDS = ("itr", "vqa")
SETTINGS = ("opt", "one", "all")
#: the rules this studio writes (schema 2, studio.decision); migrated schema-1 files keep theirs (dec.RULES_V1).
#: ITR: +1 when the mean over copies of v·d is above 0 (the paper's b_w > 0). VQA: +1 when the weighted share of
#: valid answers implying +1 is above one half; see studio.decision for invalid answers and ties.
RULES = dec.RULES_V2
THRESHOLDS = dec.THRESHOLDS
#: the optional `tracking` block (for the runtime's state tracker): field → (low, low inclusive, high)
TRACKING_FIELDS = {
    "ema_alpha": (0.0, False, 1.0),
    "p_high": (0.5, True, 1.0),
    "p_low": (0.0, True, 0.5),
    "min_dwell_s": (0.0, True, math.inf),
}
#: How a VQA recognizer reads its answers (`decision.vqa_score`): "answers", the share of valid answers implying
#: +1 (the paper's counting), or "p_yes" (`studio tune --vqa-score p_yes`), the mean over copies of P(state +1)
#: read from P(yes). Both decide by the same schema-2 rule; under p_yes every question is valid.
VQA_SCORES = ("answers", "p_yes")
SEEDING = "content-hash"
AUGMENTATION = "rgb_shift"
#: Export leaves out VQA questions weighted below this when that changes nothing on D_opt (see prune_questions).
PRUNE_BELOW = 0.1
PRUNE_TOLERANCE = 1e-3
TINY_NOTE = (
    "tiny:* models are built from a seed with random weights for tests and benchmarks: the accuracies above "
    "mean nothing and this recognizer must not be used on a robot."
)


class RecognizerError(ValueError):
    """A recognizer file or document that cannot be used; the message names the field and how to fix it."""


# --- the direction -----------------------------------------------------------------------------------------------


def fold_direction(
    text_embeddings: np.ndarray, polarities: Sequence[int], weights: Sequence[float]
) -> np.ndarray:
    """d = Σ p_i w_i q_i / Σ w_i, in float64 and then rounded once to the float32 that is stored and used."""
    q = np.asarray(text_embeddings, dtype=np.float64)
    p = np.asarray(polarities, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    if q.ndim != 2 or q.shape[0] != p.shape[0] or p.shape != w.shape:
        raise RecognizerError(
            f"cannot fold: {q.shape[0] if q.ndim == 2 else '?'} text embeddings, {p.shape[0]} polarities and "
            f"{w.shape[0]} weights must be one per prompt"
        )
    total = w.sum()
    if not total > 0:
        raise RecognizerError(
            "cannot fold: all prompt weights are 0; at least one prompt needs a positive weight"
        )
    return ((p * w) @ q / total).astype(np.float32)


def encode_direction(direction: np.ndarray) -> dict[str, Any]:
    vec = np.ascontiguousarray(direction, dtype="<f4").ravel()
    return {
        "dtype": "float32",
        "byteorder": "little",
        "dim": int(vec.shape[0]),
        "base64": base64.b64encode(vec.tobytes()).decode("ascii"),
    }


def decode_direction(field: Mapping[str, Any]) -> np.ndarray:
    """The stored float32 vector, exactly; RecognizerError if the bytes do not match the recorded dimension."""
    try:
        raw = base64.b64decode(field["base64"], validate=True)
    except (ValueError, TypeError) as err:
        raise RecognizerError(
            "field 'direction.base64' is not valid base64; re-export the recognizer with `studio export`"
        ) from err
    dim = field["dim"]
    if len(raw) != 4 * dim:
        raise RecognizerError(
            f"field 'direction.base64' holds {len(raw)} bytes but 'direction.dim' = {dim} needs {4 * dim} "
            "(float32); the file was truncated or edited — re-export it with `studio export`"
        )
    vec = np.frombuffer(raw, dtype="<f4").astype(np.float32)
    if not np.all(np.isfinite(vec)):
        raise RecognizerError("field 'direction' contains NaN or infinity; re-export the recognizer")
    return vec


# --- decision rules (shared by the runtime and the parity tests) -------------------------------------------------


def itr_scores(copy_embeddings: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """(n, n_rand, d) image embeddings → (n,) mean over copies of v·d."""
    emb = np.asarray(copy_embeddings, dtype=np.float32)
    return (emb @ np.asarray(direction, dtype=np.float32)).mean(axis=1)


def yes_shares(parsed: Sequence[Sequence[str]], polarities: Sequence[int]) -> np.ndarray:
    """One image's answers [copy][question] → (n_q,) share y_i of valid answers implying +1 (0 when all invalid).

    "yes" implies the prompt's polarity p_i and "no" implies −p_i; "invalid" answers are ignored. The valid mask
    that schema 2 needs comes with studio.decision.shares_and_valid.
    """
    try:
        return dec.shares_and_valid(parsed, polarities)[0]
    except dec.DecisionError as err:
        raise RecognizerError(str(err)) from None


def vqa_scores(shares: np.ndarray, weights: Sequence[float]) -> np.ndarray:
    """Schema 1's rule: (n, n_q) shares y_i (0 where invalid) → (n,) Σ w_i y_i / Σ w_i."""
    shares = np.asarray(shares, dtype=np.float64)
    return dec.vqa_scores(shares, np.ones(shares.shape, bool), weights, dec.RULES_V1["vqa"])


decide = dec.decide  # schema 1's rule for one score: +1 strictly above the threshold, else −1


# --- migration ---------------------------------------------------------------------------------------------------


def _migrate_1_to_2(doc: dict[str, Any]) -> dict[str, Any]:
    """Schema 1 → 2: no calibration and no abstention band, and the old `decision.rule` kept, so a schema-1 file
    predicts exactly what it predicted (invalid VQA questions vote −1, ties go to −1, never unsure, p absent)."""
    doc["schema_version"] = 2
    doc.setdefault("calibration", None)
    doc.setdefault("abstain", None)
    return doc


def _migrate_2_to_3(doc: dict[str, Any]) -> dict[str, Any]:
    """Schema 2 → 3: the preprocessing contract names its augmentation order, and every older file was tuned with
    the shift-then-resize one (the torch path), so it keeps predicting exactly as it did. No ONNX tower."""
    doc["schema_version"] = 3
    doc["preprocess"] = {**doc.get("preprocess", {}), "order": SHIFT_FIRST}
    return doc


#: version v → a function turning a version-v document into a version-(v+1) one; each has a test with a real
#: old file (tests/golden/). When the layout changes, bump SCHEMA_VERSION and add MIGRATIONS[old].
MIGRATIONS: dict[int, Callable[[dict[str, Any]], dict[str, Any]]] = {1: _migrate_1_to_2, 2: _migrate_2_to_3}


def migrate(doc: dict[str, Any]) -> dict[str, Any]:
    """Bring a document to SCHEMA_VERSION step by step, or refuse a version this studio cannot read."""
    if not isinstance(doc, dict):
        raise RecognizerError(f"a recognizer must be a JSON object, not {type(doc).__name__}")
    if "schema_version" not in doc:
        raise RecognizerError(
            "field 'schema_version' is missing: this is not a State Studio recognizer (or it was cut); "
            "export one with `studio export PROJECT -o FILE.json`"
        )
    version = doc["schema_version"]
    if not isinstance(version, int) or isinstance(version, bool):
        raise RecognizerError(
            f"field 'schema_version' must be an integer, not {json.dumps(version)}; this studio reads version "
            f"{SCHEMA_VERSION}"
        )
    if version > SCHEMA_VERSION:
        raise RecognizerError(
            f"unknown schema_version {version}: this studio ({studio.__version__}) reads versions up to "
            f"{SCHEMA_VERSION}; upgrade State Studio on this machine"
        )
    while version < SCHEMA_VERSION:
        step = MIGRATIONS.get(version)
        if step is None:
            raise RecognizerError(
                f"unknown schema_version {version}: no migration from it to version {SCHEMA_VERSION} exists; "
                "re-export the recognizer with `studio export`"
            )
        doc = step(dict(doc))
        if doc.get("schema_version") != version + 1:
            raise RecognizerError(
                f"internal error: the migration from version {version} did not reach {version + 1}"
            )
        version += 1
    return doc


# --- validation --------------------------------------------------------------------------------------------------

_HEX64 = re.compile(r"^[0-9a-f]{64}$")
_CREATED = re.compile(r"^\d{4}-\d{2}-\d{2}T\d{2}:\d{2}:\d{2}(\.\d+)?(Z|\+00:00)$")
_FIX = "re-export the recognizer with `studio export` (or correct the file by hand)"


def _typename(value: Any) -> str:
    return (
        "null"
        if value is None
        else {
            bool: "boolean",
            int: "integer",
            float: "number",
            str: "string",
            list: "array",
            dict: "object",
        }.get(type(value), type(value).__name__)
    )


@dataclass
class _Checker:
    doc: Mapping[str, Any]

    def get(self, path: str, want: str, *, optional: bool = False, nullable: bool = False) -> Any:
        """The value at a dotted path, type-checked; RecognizerError names the field, what it should be, the fix."""
        node: Any = self.doc
        parts = path.split(".")
        for i, part in enumerate(parts):
            if isinstance(node, list) and part.isdigit() and int(part) < len(node):
                node = node[int(part)]
                continue
            if not isinstance(node, Mapping):
                raise RecognizerError(f"field '{'.'.join(parts[:i])}' must be an object; {_FIX}")
            if part not in node:
                if optional:
                    return None
                raise RecognizerError(f"field '{path}' is missing: it should be {want}; {_FIX}")
            node = node[part]
        if node is None and nullable:
            return None
        if not _is(node, want):
            raise RecognizerError(
                f"field '{path}' should be {want}, but it is {_typename(node)} {json.dumps(node)[:60]}; {_FIX}"
            )
        return node


_TYPES = ("integer", "number", "boolean", "object", "list", "string")


def _is(value: Any, want: str) -> bool:
    """Type check by the first type word in the description, so each field's message and check are one string."""
    found = [(want.find(t), t) for t in _TYPES if t in want]
    typ = min(found)[1] if found else "string"
    if typ == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    if typ == "number":
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if typ == "boolean":
        return isinstance(value, bool)
    if typ == "object":
        return isinstance(value, Mapping)
    if typ == "list":
        return isinstance(value, list)
    return isinstance(value, str) and (value.strip() != "" or "may be empty" in want)


def _check_prompt(c: _Checker, path: str) -> None:
    c.get(f"{path}.text", "a non-blank string (the prompt text)")
    pol = c.get(f"{path}.polarity", "an integer, +1 or -1")
    if pol not in (1, -1):
        raise RecognizerError(f"field '{path}.polarity' must be +1 or -1, not {pol}; {_FIX}")
    c.get(f"{path}.pair", "an integer pair id or null", nullable=True)
    w = c.get(f"{path}.weight", "a number in [0, 1]")
    if not 0 <= w <= 1:
        raise RecognizerError(f"field '{path}.weight' must lie in [0, 1], not {w}; {_FIX}")


def check_fields(doc: Mapping[str, Any]) -> None:
    """Hand-written validation of a current-version document: every message names the field and the fix.

    It covers what the JSON Schema says and what a schema cannot (the direction's bytes, weights summing to more
    than 0), so a robot without `jsonschema` installed gets the same protection.
    """
    c = _Checker(doc)
    version = c.get("schema_version", f"the integer {SCHEMA_VERSION}")
    if version != SCHEMA_VERSION:
        raise RecognizerError(f"field 'schema_version' must be {SCHEMA_VERSION} here, not {version}; {_FIX}")
    created = c.get("created", "the UTC creation time in ISO 8601, e.g. 2024-05-01T12:00:00Z")
    if not _CREATED.match(created):
        raise RecognizerError(
            f"field 'created' should be a UTC time in ISO 8601 such as 2024-05-01T12:00:00Z, not {created!r}; {_FIX}"
        )
    c.get("studio_version", "a string (the State Studio version that wrote the file)")
    kind = c.get("kind", "a string, 'itr' or 'vqa'")
    if kind not in KINDS:
        raise RecognizerError(f"field 'kind' must be 'itr' or 'vqa', not {kind!r}; {_FIX}")
    c.get("model", "an object with 'spec' and 'weights_sha256'")
    c.get("model.spec", "a string, the model spec (e.g. 'tiny:itr')")
    sha = c.get("model.weights_sha256", "a string of 64 lower-case hex digits (sha256 of the weights)")
    if not _HEX64.match(sha):
        raise RecognizerError(
            f"field 'model.weights_sha256' must be 64 lower-case hex digits (a sha256), not {sha!r}; {_FIX}"
        )
    c.get("preprocess", "an object (the scorer's preprocessing contract)")
    order = c.get("preprocess.order", f"a string, one of {', '.join(ORDERS)}")
    if order not in ORDERS:
        raise RecognizerError(
            f"field 'preprocess.order' must be one of {', '.join(ORDERS)}, not {order!r}; {_FIX}"
        )
    if "onnx" in doc:
        c.get("onnx.file", "a file name ending in .onnx, beside the recognizer JSON")
        c.get("onnx.sha256", "64 lower-case hex digits (the .onnx file's sha256)")
        name = doc["onnx"]["file"]
        if (
            not name.endswith(".onnx")
            or "/" in name
            or "\\" in name
            or not _HEX64.match(doc["onnx"]["sha256"])
        ):
            raise RecognizerError(
                f"field 'onnx' must name a .onnx file beside the recognizer and its sha256, not {doc['onnx']!r}; {_FIX}"
            )
        if kind != "itr" or order != RESIZE_FIRST:
            raise RecognizerError(
                f"field 'onnx' is for ITR recognizers of order {RESIZE_FIRST!r} only; {_FIX}"
            )
    if c.get("preprocess.colour_order", "the string 'RGB'") != "RGB":
        raise RecognizerError(f"field 'preprocess.colour_order' must be 'RGB'; {_FIX}")
    for key in ("height", "width"):
        if c.get(f"preprocess.{key}", "an integer ≥ 1 (pixels fed to the model)") < 1:
            raise RecognizerError(f"field 'preprocess.{key}' must be at least 1; {_FIX}")
    c.get("preprocess.resize_mode", "a string (shortest, squash or longest)")
    c.get("preprocess.crop", "a string (center, pad or none)")
    for key in ("mean", "std"):
        values = c.get(f"preprocess.{key}", "a list of 3 numbers (R, G, B)")
        if (
            len(values) != 3
            or not all(_is(v, "a number") for v in values)
            or (key == "std" and min(values) <= 0)
        ):
            raise RecognizerError(
                f"field 'preprocess.{key}' must be 3 numbers (R, G, B){' above 0' if key == 'std' else ''}, "
                f"not {values}; {_FIX}"
            )
    c.get("augmentation", "an object with method, n_rand, max_shift and seeding")
    method = c.get("augmentation.method", f"the string {AUGMENTATION!r}")
    if method != AUGMENTATION:
        raise RecognizerError(f"field 'augmentation.method' must be {AUGMENTATION!r}, not {method!r}; {_FIX}")
    n_rand = c.get("augmentation.n_rand", "an integer ≥ 1 (RGB-shifted copies per image)")
    if n_rand < 1:
        raise RecognizerError(f"field 'augmentation.n_rand' must be at least 1, not {n_rand}; {_FIX}")
    shift = c.get("augmentation.max_shift", "a number in [0, 1]")
    if not 0 <= shift <= 1:
        raise RecognizerError(f"field 'augmentation.max_shift' must lie in [0, 1], not {shift}; {_FIX}")
    seeding = c.get("augmentation.seeding", f"the string {SEEDING!r}")
    if seeding != SEEDING:
        raise RecognizerError(f"field 'augmentation.seeding' must be {SEEDING!r}, not {seeding!r}; {_FIX}")
    c.get("states", "an object with 'positive' and 'negative' state names")
    pos = c.get("states.positive", "a non-blank string (the state with label +1)")
    neg = c.get("states.negative", "a non-blank string (the state with label -1)")
    if pos == neg:
        raise RecognizerError(
            f"fields 'states.positive' and 'states.negative' are both {pos!r}; they must differ"
        )
    prompts = c.get("prompts", "a list of prompts (text, polarity, pair, weight)")
    if not prompts:
        raise RecognizerError(f"field 'prompts' is empty: a recognizer needs at least one prompt; {_FIX}")
    for i in range(len(prompts)):
        _check_prompt(c, f"prompts.{i}")
    if not sum(p["weight"] for p in prompts) > 0:
        raise RecognizerError(f"field 'prompts': all weights are 0, so no decision is possible; {_FIX}")
    c.get("decision", "an object with 'rule' and 'threshold'")
    rule = c.get("decision.rule", f"the string {RULES[kind]!r}")
    if kind == "vqa":
        score = c.get("decision.vqa_score", "a string, 'answers' or 'p_yes'", optional=True) or "answers"
        if score not in VQA_SCORES:
            raise RecognizerError(
                f"field 'decision.vqa_score' must be 'answers' or 'p_yes', not {score!r}; {_FIX}"
            )
        if score == "p_yes" and rule != RULES["vqa"]:
            raise RecognizerError(
                f"field 'decision.rule' must be {RULES['vqa']!r} for a vqa recognizer scored by p_yes, "
                f"not {rule!r}; {_FIX}"
            )
    if rule not in (RULES[kind], dec.RULES_V1[kind]):
        raise RecognizerError(
            f"field 'decision.rule' must be {RULES[kind]!r} (or schema 1's {dec.RULES_V1[kind]!r}) for a {kind} "
            f"recognizer, not {rule!r}; {_FIX}"
        )
    _check_trust(c)
    c.get("decision.threshold", "a number")
    if kind == "itr":
        c.get("direction", "an object (the folded direction: dtype, byteorder, dim, base64)")
        if c.get("direction.dtype", "the string 'float32'") != "float32":
            raise RecognizerError(f"field 'direction.dtype' must be 'float32'; {_FIX}")
        if c.get("direction.byteorder", "the string 'little'") != "little":
            raise RecognizerError(f"field 'direction.byteorder' must be 'little'; {_FIX}")
        dim = c.get("direction.dim", "an integer ≥ 1")
        if dim < 1:
            raise RecognizerError(f"field 'direction.dim' must be at least 1, not {dim}; {_FIX}")
        c.get("direction.base64", "a string (base64 of the little-endian float32 bytes)")
        decode_direction(doc["direction"])
    if c.get("pruning", "an object", optional=True) is not None:
        c.get("pruning.below", "a number ≥ 0")
        c.get("pruning.tolerance", "a number ≥ 0")
        c.get("pruning.e_before", "a number")
        c.get("pruning.e_after", "a number")
        for i in range(len(c.get("pruning.pruned", "a list of prompts"))):
            _check_prompt(c, f"pruning.pruned.{i}")
    c.get("model_card", "an object (project, setting, seed, engine, data, accuracy, random_weights, note)")
    c.get("model_card.project", "a string, the project name (may be empty)")
    setting = c.get("model_card.setting", "a string, 'opt', 'one' or 'all'")
    if setting not in SETTINGS:
        raise RecognizerError(
            f"field 'model_card.setting' must be 'opt', 'one' or 'all', not {setting!r}; {_FIX}"
        )
    c.get("model_card.seed", "an integer or null", nullable=True)
    c.get("model_card.engine", "a string or null", nullable=True)
    c.get("model_card.data", "an object with n_opt and n_eval")
    for key in ("n_opt", "n_eval"):
        n = c.get(f"model_card.data.{key}", "an integer ≥ 0 (number of images)")
        if n < 0:
            raise RecognizerError(f"field 'model_card.data.{key}' must be ≥ 0, not {n}; {_FIX}")
    acc = c.get("model_card.accuracy", "an object: setting → split → accuracy")
    for s, splits in acc.items():
        c.get(f"model_card.accuracy.{s}", "an object: split → accuracy in [0, 1] or null")
        for split in splits:
            a = c.get(f"model_card.accuracy.{s}.{split}", "a number in [0, 1] or null", nullable=True)
            if a is not None and not 0 <= a <= 1:
                raise RecognizerError(
                    f"field 'model_card.accuracy.{s}.{split}' must lie in [0, 1], not {a}; {_FIX}"
                )
    c.get("model_card.random_weights", "a boolean (true for tiny:* models)")
    c.get("model_card.note", "a string (may be empty)")
    check_ranges(doc)


#: Limits no real recognizer comes near: past them a file asks for absurd work or its decision means nothing.
MAX_N_RAND = 100  # model passes per image per prediction
MAX_PROMPTS = 5000  # as studio.prompts.MAX_PROMPTS: a tuned prompt set never holds more
MAX_PROMPT_CHARS = 1000  # a text model's context is far shorter (CLIP: 77 tokens); beyond it text is dropped
MAX_FILE_BYTES = 20_000_000  # a 1024-d direction is 6 kB; 5000 long prompts are 5 MB


def check_ranges(doc: Mapping[str, Any]) -> None:
    """The range checks the type checks leave out (the fields' types are already checked)."""
    kind, threshold = doc["kind"], doc["decision"]["threshold"]
    lo, hi = (
        (0.0, 1.0) if kind == "vqa" else (-1.0, 1.0)
    )  # a yes share; a mean of unit·(mean of unit) vectors
    if not lo <= threshold <= hi:
        raise RecognizerError(
            f"field 'decision.threshold' must lie in [{lo:g}, {hi:g}] for a {kind} recognizer (its score does), "
            f"not {threshold}: every image would get the same state; {_FIX}"
        )
    n_rand = doc["augmentation"]["n_rand"]
    if n_rand > MAX_N_RAND:
        raise RecognizerError(
            f"field 'augmentation.n_rand' is {n_rand}; the limit is {MAX_N_RAND} (one model pass each); {_FIX}"
        )
    prompts = doc["prompts"]
    if len(prompts) > MAX_PROMPTS:
        raise RecognizerError(
            f"field 'prompts' holds {len(prompts)} prompts; the limit is {MAX_PROMPTS}; {_FIX}"
        )
    seen: dict[str, int] = {}
    for i, p in enumerate(prompts):
        if len(p["text"]) > MAX_PROMPT_CHARS:
            raise RecognizerError(
                f"field 'prompts.{i}.text' is {len(p['text'])} characters; the limit is {MAX_PROMPT_CHARS} "
                f"(a model's text context is far shorter); {_FIX}"
            )
        if p["text"] in seen:
            raise RecognizerError(
                f"fields 'prompts.{seen[p['text']]}' and 'prompts.{i}' hold the same text {p['text'][:60]!r}; "
                f"each prompt appears once; {_FIX}"
            )
        seen[p["text"]] = i
    if kind == "itr" and not np.any(decode_direction(doc["direction"])):
        raise RecognizerError(f"field 'direction' is all zeros: every image would score 0; {_FIX}")


def _check_trust(c: _Checker) -> None:
    """Schema 2's calibration, abstention and optional tracking blocks (studio.decision says what they mean)."""
    if c.get("calibration", "an object (method, slope, n) or null", nullable=True) is not None:
        method = c.get("calibration.method", f"the string {dec.CALIBRATION_METHOD!r}")
        if method != dec.CALIBRATION_METHOD:
            raise RecognizerError(
                f"field 'calibration.method' must be {dec.CALIBRATION_METHOD!r}, not {method!r}; {_FIX}"
            )
        if c.get("calibration.slope", "a number ≥ 0 (p = σ(slope · margin))") < 0:
            raise RecognizerError(f"field 'calibration.slope' must be ≥ 0; {_FIX}")
        if c.get("calibration.n", "an integer ≥ 0 (out-of-fold images it was fitted on)") < 0:
            raise RecognizerError(f"field 'calibration.n' must be ≥ 0; {_FIX}")
    if (
        c.get(
            "abstain", "an object (half_width, target_error, met, error, coverage, n) or null", nullable=True
        )
        is not None
    ):
        h = c.get("abstain.half_width", "a number in [0, 0.5] (unsure when |p − 0.5| ≤ it)")
        if not 0 <= h <= 0.5:
            raise RecognizerError(f"field 'abstain.half_width' must lie in [0, 0.5], not {h}; {_FIX}")
        for key in ("target_error", "error", "coverage"):
            v = c.get(f"abstain.{key}", "a number in [0, 1] or null", nullable=key != "target_error")
            if v is not None and not 0 <= v <= 1:
                raise RecognizerError(f"field 'abstain.{key}' must lie in [0, 1], not {v}; {_FIX}")
        c.get("abstain.met", "a boolean (whether the band meets its target error)")
        if c.get("abstain.n", "an integer ≥ 0 (out-of-fold images it was chosen on)") < 0:
            raise RecognizerError(f"field 'abstain.n' must be ≥ 0; {_FIX}")
    tracking = c.get(
        "tracking", "an object (ema_alpha, p_high, p_low, min_dwell_s, each optional)", optional=True
    )
    if tracking is not None:
        extra = sorted(set(tracking) - set(TRACKING_FIELDS))
        if extra:
            raise RecognizerError(
                f"field 'tracking.{extra[0]}' is not known; tracking may hold {', '.join(TRACKING_FIELDS)}; {_FIX}"
            )
        for key, (low, inclusive, high) in TRACKING_FIELDS.items():
            v = c.get(f"tracking.{key}", "a number", optional=True)
            if v is not None and not ((v >= low if inclusive else v > low) and v <= high):
                span = f"{'[' if inclusive else '('}{low:g}, {high:g}]".replace("inf]", "∞)")
                raise RecognizerError(f"field 'tracking.{key}' must lie in {span}, not {v}; {_FIX}")
        lo, hi = tracking.get("p_low"), tracking.get("p_high")
        if lo is not None and hi is not None and lo > hi:
            raise RecognizerError(f"field 'tracking.p_low' ({lo}) is above 'tracking.p_high' ({hi}); {_FIX}")


def _schema_errors(doc: Mapping[str, Any]) -> list[str]:
    """Errors from the shipped JSON Schema, or [] where `jsonschema` or the schema file is not installed."""
    try:
        import jsonschema
    except ImportError:
        return []
    try:
        schema = json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return []
    validator = jsonschema.Draft202012Validator(schema)
    out = []
    for err in sorted(validator.iter_errors(doc), key=lambda e: list(e.absolute_path)):
        where = ".".join(str(p) for p in err.absolute_path) or "(top level)"
        out.append(f"field '{where}': {err.message}")
    return out


def validate(doc: Mapping[str, Any]) -> None:
    """Refuse a document that the hand checks or the JSON Schema reject; RecognizerError says which field."""
    check_fields(doc)
    errors = _schema_errors(doc)
    if errors:
        raise RecognizerError(
            "the recognizer does not match its schema: " + "; ".join(errors[:5]) + f"; {_FIX}"
        )


# --- files -------------------------------------------------------------------------------------------------------


def to_json(doc: Mapping[str, Any]) -> str:
    return json.dumps(doc, indent=2, ensure_ascii=False) + "\n"


def save(doc: Mapping[str, Any], path: str | os.PathLike) -> Path:
    """Validate, then write atomically: an invalid document never reaches the disk or replaces a good file."""
    validate(doc)
    target = Path(path)
    if target.is_dir():
        raise RecognizerError(
            f"{target} is a folder: give the recognizer a file name, e.g. {target / 'door.json'}"
        )
    try:
        return write_text_atomic(target, to_json(doc))
    except OSError as err:
        raise RecognizerError(f"{target}: cannot be written ({err.strerror or err})") from err


def load_document(path: str | os.PathLike) -> dict[str, Any]:
    """Read, migrate and validate a recognizer file; RecognizerError names the file and the problem."""
    path = Path(path)
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode):  # a FIFO would hang the read, /dev/zero would fill memory
            raise RecognizerError(f"{path}: not a regular file")
        if st.st_size > MAX_FILE_BYTES:
            raise RecognizerError(
                f"{path}: {st.st_size / 1e6:.0f} MB; a recognizer file is at most {MAX_FILE_BYTES / 1e6:.0f} MB"
            )
        with open(path, "rb") as fh:
            text = fh.read(MAX_FILE_BYTES + 1).decode("utf-8")
    except FileNotFoundError:
        raise RecognizerError(f"{path}: no such recognizer file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise RecognizerError(f"{path}: cannot be read ({err})") from err
    if len(text) > MAX_FILE_BYTES:
        raise RecognizerError(f"{path}: a recognizer file is at most {MAX_FILE_BYTES / 1e6:.0f} MB")
    return parse_document(text, name=str(path))


def parse_document(text: str, name: str = "<recognizer>") -> dict[str, Any]:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as err:
        raise RecognizerError(
            f"{name}: not valid JSON (line {err.lineno}, column {err.colno}: {err.msg})"
        ) from None
    except RecursionError:
        raise RecognizerError(f"{name}: the JSON is nested too deeply to be a recognizer") from None
    try:
        doc = migrate(doc)
        validate(doc)
    except RecognizerError as err:
        raise RecognizerError(f"{name}: {err}") from None
    except RecursionError:  # a deep value where a field is expected
        raise RecognizerError(f"{name}: a field is nested too deeply to be a recognizer") from None
    return doc


# --- building ----------------------------------------------------------------------------------------------------


def utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def model_card(
    *,
    spec: str,
    setting: str,
    project: str = "",
    seed: int | None = None,
    engine: str | None = None,
    n_opt: int = 0,
    n_eval: int = 0,
    accuracy: Mapping[str, Mapping[str, float | None]] | None = None,
    note: str = "",
    random_weights: bool | None = None,
) -> dict[str, Any]:
    """The model card: where the weights came from and how well they did — flagged when the model is random.

    random_weights: the scorer's flag (openclip-random:*, a tiny hf-vlm folder); None: tiny:* specs only."""
    random_weights = spec.startswith(("tiny:", "openclip-random:")) or bool(random_weights)
    if random_weights:
        note = (note + " " if note else "") + TINY_NOTE
    return {
        "project": project,
        "setting": setting,
        "seed": seed,
        "engine": engine,
        "data": {"n_opt": int(n_opt), "n_eval": int(n_eval)},
        "accuracy": {s: dict(v) for s, v in (accuracy or {}).items()},
        "random_weights": random_weights,
        "note": note,
    }


def build(
    *,
    kind: str,
    prompts: Sequence[Any],
    weights: Sequence[float],
    states: tuple[str, str],
    spec: str,
    weights_sha256: str,
    preprocess: Mapping[str, Any],
    card: Mapping[str, Any],
    text_embeddings: np.ndarray | None = None,
    n_rand: int = 5,
    max_shift: float = 0.1,
    pruning: Mapping[str, Any] | None = None,
    created: str | None = None,
    calibration: dec.Calibration | None = None,
    abstain: dec.Abstain | None = None,
    tracking: Mapping[str, float] | None = None,
    vqa_score: str = "answers",
) -> dict[str, Any]:
    """Assemble and validate a recognizer document; `prompts` are studio.prompts.Prompt (text, polarity, pair).

    No calibration: `p` is absent. No abstain band: nothing is ever unsure, a tie goes to −1 (only ALL made from
    the templates alone is built so). `tracking` is written only when given. vqa_score (VQA only): "answers" or
    "p_yes", how the run was tuned and how the robot must decide.
    """
    if kind not in KINDS:
        raise RecognizerError(f"kind must be 'itr' or 'vqa', not {kind!r}")
    if vqa_score not in VQA_SCORES:
        raise RecognizerError(f"vqa_score must be 'answers' or 'p_yes', not {vqa_score!r}")
    w = [float(x) for x in weights]
    if len(w) != len(prompts):
        raise RecognizerError(f"{len(w)} weights for {len(prompts)} prompts: they must be one per prompt")
    doc: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "created": created or utc_now(),
        "studio_version": studio.__version__,
        "kind": kind,
        "model": {"spec": spec, "weights_sha256": weights_sha256},
        "preprocess": {"order": SHIFT_FIRST, **dict(preprocess)},
        "augmentation": {
            "method": AUGMENTATION,
            "n_rand": int(n_rand),
            "max_shift": float(max_shift),
            "seeding": SEEDING,
        },
        "states": {"positive": states[0], "negative": states[1]},
        "prompts": [_prompt_dict(p, wi) for p, wi in zip(prompts, w, strict=True)],
        "decision": {"rule": RULES[kind], "threshold": THRESHOLDS[kind]},
        "calibration": None if calibration is None else calibration.to_json(),
        "abstain": None if abstain is None else abstain.to_json(),
    }
    if tracking is not None:
        doc["tracking"] = {k: float(v) for k, v in tracking.items()}
    if (
        kind == "vqa" and vqa_score != "answers"
    ):  # absent means answers, so answer-counting files stay as frozen
        doc["decision"]["vqa_score"] = vqa_score
    if kind == "itr":
        if text_embeddings is None:
            raise RecognizerError(
                "an ITR recognizer needs the prompts' text embeddings to fold the direction"
            )
        doc["direction"] = encode_direction(fold_direction(text_embeddings, [p.polarity for p in prompts], w))
    if pruning is not None:
        doc["pruning"] = dict(pruning)
    doc["model_card"] = dict(card)
    validate(doc)
    return doc


def _prompt_dict(p: Any, weight: float) -> dict[str, Any]:
    return {
        "text": p.text,
        "polarity": int(p.polarity),
        "pair": None if p.pair is None else int(p.pair),
        "weight": float(weight),
    }


# --- pruning (VQA) -----------------------------------------------------------------------------------------------


@dataclass
class Pruning:
    """Which questions export left out and why it was safe: the record that goes into the recognizer."""

    keep: list[int]  # indices of the questions kept, in the original order
    pruned: list[int]
    e_before: float
    e_after: float
    below: float
    tolerance: float

    def record(self, prompts: Sequence[Any], weights: Sequence[float]) -> dict[str, Any]:
        return {
            "below": float(self.below),
            "tolerance": float(self.tolerance),
            "pruned": [_prompt_dict(prompts[i], weights[i]) for i in self.pruned],
            "e_before": float(self.e_before),
            "e_after": float(self.e_after),
        }


def prune_questions(
    problem: Any, weights: Sequence[float], *, below: float = PRUNE_BELOW, tolerance: float = PRUNE_TOLERANCE
) -> Pruning:
    """Leave out low-weight VQA questions that do not matter on D_opt: a robot pays a forward per question.

    `problem` is the studio.objective.Problem of D_opt. Candidates (weight < `below`) are tried from the lightest
    up; each is dropped for good when, with it and all those dropped before set to 0, every D_opt prediction stays
    the same and E (the paper's E_VQA) falls by at most `tolerance` (the α term moves with any weight change, so
    "unchanged" means up to this much; exact zeros always go). Weight-0 questions change nothing and always go.
    """
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (problem.n_prompts,):
        raise RecognizerError(f"{w.shape[0]} weights for {problem.n_prompts} questions")
    e_before = float(problem.fitness_one(w))
    pred_before = problem.predict(w)[0]
    current = w.copy()
    pruned: list[int] = []
    for i in sorted(np.flatnonzero(w < below), key=lambda i: (w[i], i)):
        trial = current.copy()
        trial[i] = 0.0
        if not trial.sum() > 0:
            break  # never prune the last question
        if w[i] == 0 or (
            np.array_equal(problem.predict(trial)[0], pred_before)
            and problem.fitness_one(trial) >= e_before - tolerance
        ):
            current = trial
            pruned.append(int(i))
    keep = [i for i in range(w.shape[0]) if i not in set(pruned)]
    return Pruning(
        keep=keep,
        pruned=sorted(pruned),
        e_before=e_before,
        e_after=float(problem.fitness_one(current)),
        below=below,
        tolerance=tolerance,
    )


# --- from a tuning run -------------------------------------------------------------------------------------------


def build_from_run(
    run: Any,
    *,
    states: tuple[str, str],
    scorer: Any,
    setting: str = "opt",
    d_opt_problem: Any = None,
    prune_below: float = PRUNE_BELOW,
    tolerance: float = PRUNE_TOLERANCE,
    created: str | None = None,
    calibration: dec.Calibration | None = None,
    abstain: dec.Abstain | None = None,
    d_eval_problem: Any = None,
) -> dict[str, Any]:
    """The recognizer of one setting (opt, one, all) of a studio.runs.TuningRun.

    `scorer` is the run's model (it embeds the prompts to fold the ITR direction, and its checksum must be the
    run's). For VQA, `d_opt_problem` (the studio.objective.Problem of the run's D_opt) enables pruning. Given the
    problems, the card's accuracy of this setting is measured again on what is exported (pruned questions at 0).
    `calibration` and `abstain` come from studio.evaluate.calibrate; a tuned recognizer always has a band (with
    none given: ties only, so a tie is unsure as tuning counted it).
    """
    if setting not in SETTINGS:
        raise RecognizerError(f"setting must be one of {', '.join(SETTINGS)}, not {setting!r}")
    if scorer.kind != run.kind:
        raise RecognizerError(f"the run is {run.kind} but model {scorer.spec!r} is {scorer.kind}")
    if scorer.weights_sha256 != run.weights_sha256:
        raise RecognizerError(
            f"model {run.model_spec!r} here has weights with sha256 {scorer.weights_sha256[:12]}…, but the run was "
            f"tuned with {run.weights_sha256[:12]}…: re-tune with these weights (`studio tune`) before exporting"
        )
    prompts = list(run.prompts)
    weights = np.asarray(run.weights[setting], dtype=np.float64)
    exported = weights.copy()  # the full-length weights the exported recognizer amounts to
    pruning = None
    vqa_score = getattr(run, "vqa_score", "answers")
    if run.kind == "vqa" and d_opt_problem is not None and prune_below > 0:
        pr = prune_questions(d_opt_problem, weights, below=prune_below, tolerance=tolerance)
        pruning = pr.record(prompts, weights)
        exported[pr.pruned] = 0.0
        prompts = [prompts[i] for i in pr.keep]
        weights = weights[pr.keep]
    card = model_card(
        spec=run.model_spec,
        setting=setting,
        project=run.project,
        seed=run.seed,
        engine=run.engine,
        n_opt=len(run.opt_ids),
        n_eval=len(run.eval_ids),
        accuracy={s: {f"d_{split}": v for split, v in row.items()} for s, row in run.accuracies.items()},
        random_weights=bool(getattr(run, "random_weights", False)),
    )
    for split, problem in (("opt", d_opt_problem), ("eval", d_eval_problem)):
        if problem is not None:  # measured on what is exported, by the rule the robot runs
            card["accuracy"].setdefault(setting, {})[f"d_{split}"] = float(problem.accuracy(exported))
    if abstain is None:
        abstain = dec.TIES_ONLY
        card["note"] = _join(
            card["note"],
            "no calibration: cross-validation was not possible, so p is absent; only ties are unsure",
        )
    elif not abstain.met:
        err = "-" if abstain.error is None else f"{100 * abstain.error:.0f} %"
        card["note"] = _join(
            card["note"],
            f"the abstention target (error ≤ {100 * abstain.target_error:g} % on the answered out-of-fold images) "
            f"cannot be met; the band exported is the closest: error {err} at coverage "
            f"{100 * (abstain.coverage or 0):.0f} %",
        )
    card["tuning"] = {
        "created": run.created,
        "generations_run": run.generations_run,
        "stopped_early": run.stopped,
        "run_file": run.path.name if getattr(run, "path", None) else None,
    }
    text_embeddings = None
    if run.kind == "itr":
        text_embeddings = scorer.embed_texts([p.text for p in prompts])
    return build(
        kind=run.kind,
        prompts=prompts,
        weights=weights,
        states=states,
        spec=run.model_spec,
        weights_sha256=run.weights_sha256,
        preprocess=scorer.preprocess_contract(getattr(run, "augment_order", SHIFT_FIRST)),
        card=card,
        text_embeddings=text_embeddings,
        n_rand=run.n_rand,
        max_shift=run.max_shift,
        pruning=pruning,
        created=created,
        calibration=calibration,
        abstain=abstain,
        vqa_score=vqa_score if run.kind == "vqa" else "answers",
    )


def _join(note: str, more: str) -> str:
    return f"{note} {more}." if note else f"{more[0].upper()}{more[1:]}."


def export_project(
    project: Any,
    *,
    model_spec: str | None = None,
    setting: str = "opt",
    scorer: Any = None,
    device: str | None = None,
    prune_below: float = PRUNE_BELOW,
    tolerance: float = PRUNE_TOLERANCE,
    cache: Any = None,
) -> dict[str, Any]:
    """The recognizer of a studio.project.Project's latest tuning run of `model_spec` (default: the project's).

    For VQA the D_opt answers come from the score cache (computed only where missing) to check what pruning
    changes; `cache` is a diskcache.Cache or a folder, None for the default.
    """
    from studio.runs import latest_run

    spec = model_spec or project.model
    run = latest_run(project, spec)
    if run is None and setting != "all":
        raise RecognizerError(
            f"project {project.name!r} has no tuning run of model {spec!r}: run "
            f"`studio tune {project.root} --model {spec}` first (or export --setting all, which needs no images)"
        )
    if scorer is None:
        from studio.models import create_scorer

        scorer = create_scorer(spec, device=device)
    if run is None:
        return build_all_untuned(project, scorer)
    if scorer.weights_sha256 != run.weights_sha256:
        build_from_run(
            run, states=(project.positive, project.negative), scorer=scorer
        )  # refuses, naming both
    from studio.evaluate import calibrate
    from studio.objective import problem_from_scores
    from studio.scores import compute_scores

    ids = list(run.opt_ids) + list(run.eval_ids)
    images = [(i, project.images_dir / i) for i in ids]
    scores = compute_scores(
        scorer,
        images,
        run.prompts,
        cache,
        n_rand=run.n_rand,
        max_shift=run.max_shift,
        order=getattr(run, "augment_order", SHIFT_FIRST),
    )
    n_opt = len(run.opt_ids)
    vs = run.vqa_score
    opt = problem_from_scores(scores, run.opt_labels, np.arange(n_opt), vqa_score=vs)
    ev = (
        problem_from_scores(scores, run.eval_labels, np.arange(n_opt, len(ids)), vqa_score=vs)
        if run.eval_ids
        else None
    )
    # the k-fold runs `studio eval` and the Results tab make (fast engine, the run's GA settings and seed), so the
    # exported calibration is the one they report
    fitted = calibrate(opt, run.weights, settings=run.ga, engine="fast", seed=run.seed, eval_=None)
    cal = None if fitted is None else fitted[setting]
    return build_from_run(
        run,
        states=(project.positive, project.negative),
        scorer=scorer,
        setting=setting,
        d_opt_problem=opt,  # pruning (VQA, prune_below > 0) and the card's D_opt figure on what is exported
        prune_below=prune_below,
        tolerance=tolerance,
        calibration=None if cal is None else cal.calibration,
        abstain=None if cal is None else cal.abstain,
        d_eval_problem=ev,
    )


def build_all_untuned(project: Any, scorer: Any, *, created: str | None = None) -> dict[str, Any]:
    """ALL straight from the templates: equal weights need no labelled image at all, which is how the paper's
    Fetch robot ran (ITR, ALL). The model card says no data was used, so nobody mistakes it for a tuned one."""
    prompts = project.prompts(scorer.kind)
    settings = project.settings
    card = model_card(
        spec=scorer.spec,
        setting="all",
        project=project.name,
        note="ALL built from the templates alone: no tuning run, no labelled images, no measured accuracy.",
        random_weights=bool(getattr(scorer, "random_weights", False)),
    )
    return build(
        kind=scorer.kind,
        prompts=prompts,
        weights=[1.0] * len(prompts),
        states=(project.positive, project.negative),
        spec=scorer.spec,
        weights_sha256=scorer.weights_sha256,
        preprocess=scorer.preprocess_contract(str(settings.get("augment_order", SHIFT_FIRST))),
        card=card,
        text_embeddings=scorer.embed_texts([p.text for p in prompts]) if scorer.kind == "itr" else None,
        n_rand=int(settings.get("n_rand", 5)),
        max_shift=float(settings.get("max_shift", 0.1)),
        created=created,
    )


def summary(doc: Mapping[str, Any], path: str | os.PathLike | None = None) -> str:
    """What a person needs to know about an exported recognizer, in a few lines."""
    card = doc["model_card"]
    used = sum(1 for p in doc["prompts"] if p["weight"] > 0)
    lines = [
        f"{'wrote ' + str(path) + ': ' if path else ''}{doc['kind'].upper()} recognizer "
        f"{doc['states']['positive']!r} (+1) / {doc['states']['negative']!r} (-1), model {doc['model']['spec']}, "
        f"setting {card['setting']}, {len(doc['prompts'])} prompts ({used} with weight > 0)"
    ]
    acc = card["accuracy"].get(card["setting"], {})
    if acc:
        shown = ", ".join(f"{k} {v:.0%}" if v is not None else f"{k} -" for k, v in acc.items())
        lines.append(
            f"  accuracy at tuning: {shown} (D_opt {card['data']['n_opt']}, D_eval {card['data']['n_eval']})"
        )
    cal, band = doc.get("calibration"), doc.get("abstain")
    if cal is not None:
        lines.append(
            f"  calibrated: p = σ({cal['slope']:.4g} · margin), fitted on {cal['n']} out-of-fold images"
        )
    if band is not None:
        cov = "-" if band["coverage"] is None else f"{100 * band['coverage']:.0f} %"
        err = "-" if band["error"] is None else f"{100 * band['error']:.0f} %"
        lines.append(
            f"  unsure when |p − 0.5| ≤ {band['half_width']:.3f} or on a tie: out-of-fold coverage {cov}, error {err}"
            f" (target {100 * band['target_error']:g} % {'met' if band['met'] else 'NOT met'})"
        )
    elif cal is None:
        lines.append("  no calibration: p is absent and nothing is ever unsure")
    if "pruning" in doc:
        pr = doc["pruning"]
        lines.append(
            f"  pruned {len(pr['pruned'])} questions weighted below {pr['below']:g} "
            f"(E on D_opt {pr['e_before']:.3f} → {pr['e_after']:.3f})"
        )
    if card["random_weights"]:
        lines.append(f"  WARNING: {TINY_NOTE}")
    return "\n".join(lines)
