"""Validation of a current-version recognizer document: hand checks that name the field and the fix, then the
shipped JSON Schema where `jsonschema` is installed.

The hand checks cover everything the schema says and what a schema cannot (the direction's bytes, weights summing
to more than 0, duplicate prompts), so a robot without `jsonschema` gets the same protection.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from studio import decision as dec
from studio import states as st
from studio.augment import ORDERS, RESIZE_ORDERS, resizes_first
from studio.recognizer.format import (
    AUGMENTATION,
    FORMS,
    KINDS,
    RULES,
    RULES_K,
    SCHEMA_PATH,
    SCHEMA_VERSION,
    SEEDING,
    SETTINGS,
    TRACKING_FIELDS,
    VQA_SCORES,
    RecognizerError,
    decode_direction,
    decode_directions,
)

_HEX64 = re.compile(r"^[0-9a-f]{64}$")
_CREATED = re.compile(r"^\d{4}-\d{2}-\d{2}T\d{2}:\d{2}:\d{2}(\.\d+)?(Z|\+00:00)$")
_FIX = "re-export the recognizer with `studio export` (or correct the file by hand)"
#: A file name beside the recognizer (NAME_MAX): a longer one is this file's error, not an OSError on opening it.
MAX_FILE_NAME_BYTES = 255
#: External-data files of an ONNX tower: the exporter writes one; a few more are any other exporter's business.
MAX_EXTERNAL_FILES = 16


def _bare_name(name: Any) -> bool:
    """A file name beside the recognizer: a string, no folder, not . or .., at most MAX_FILE_NAME_BYTES."""
    return (
        isinstance(name, str)
        and name not in ("", ".", "..")
        and "/" not in name
        and "\\" not in name
        and "\x00" not in name
        and len(name.encode("utf-8", "surrogatepass")) <= MAX_FILE_NAME_BYTES
    )


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 120 else f"{text[:120]}… ({len(text):,} characters)"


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


#: The largest integer a field may hold (2**53, exact as a JSON number in every reader): the file's numbers
#: become floats and int64 arrays, where a larger one overflows.
MAX_INTEGER = 2**53

_TYPES = ("integer", "number", "boolean", "object", "list", "string")


def _is(value: Any, want: str) -> bool:
    """Type check by the first type word in the description, so each field's message and check are one string."""
    found = [(want.find(t), t) for t in _TYPES if t in want]
    typ = min(found)[1] if found else "string"
    if typ == "integer":  # bounded: a huge integer would overflow the arrays and floats it becomes
        return isinstance(value, int) and not isinstance(value, bool) and abs(value) <= MAX_INTEGER
    if typ == "number":
        if isinstance(value, int) and not isinstance(value, bool):
            return abs(value) <= MAX_INTEGER  # math.isfinite(10**400) raises OverflowError
        return isinstance(value, float) and math.isfinite(value)
    if typ == "boolean":
        return isinstance(value, bool)
    if typ == "object":
        return isinstance(value, Mapping)
    if typ == "list":
        return isinstance(value, list)
    return isinstance(value, str) and (value.strip() != "" or "may be empty" in want)


def _check_prompt(c: _Checker, path: str, n_states: int = 2) -> None:
    c.get(f"{path}.text", "a non-blank string (the prompt text)")
    pol = c.get(f"{path}.polarity", "an integer, +1 or -1")
    if pol not in (1, -1):
        raise RecognizerError(f"field '{path}.polarity' must be +1 or -1, not {pol}; {_FIX}")
    state = c.get(f"{path}.state", f"an integer state index, 0 … {n_states - 1}")
    if not 0 <= state < n_states:
        raise RecognizerError(
            f"field '{path}.state' must be a state index 0 … {n_states - 1}, not {state}; {_FIX}"
        )
    if (state == 0) != (pol == 1):
        raise RecognizerError(
            f"field '{path}.polarity' ({pol:+d}) disagrees with '{path}.state' ({state}): state 0 is polarity +1, "
            f"every other state -1; {_FIX}"
        )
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
        if not _bare_name(name) or not name.endswith(".onnx") or not _HEX64.match(doc["onnx"]["sha256"]):
            raise RecognizerError(
                f"field 'onnx' must name a .onnx file beside the recognizer (at most {MAX_FILE_NAME_BYTES} bytes) "
                f"and its sha256, not {_shown(doc['onnx'])}; {_FIX}"
            )
        external = doc["onnx"].get("external", {})
        if not isinstance(external, dict) or len(external) > MAX_EXTERNAL_FILES:
            raise RecognizerError(
                f"field 'onnx.external' must map at most {MAX_EXTERNAL_FILES} file names to their sha256, not "
                f"{_shown(external)}; {_FIX}"
            )
        for file, sha in external.items():
            if not _bare_name(file) or not isinstance(sha, str) or not _HEX64.match(sha):
                raise RecognizerError(
                    f"field 'onnx.external' must map file names beside the recognizer to their sha256, not "
                    f"{_shown({file: sha})}; {_FIX}"
                )
        if kind != "itr" or not resizes_first(order):
            raise RecognizerError(
                f"field 'onnx' is for ITR recognizers of order {' or '.join(map(repr, RESIZE_ORDERS))} only; {_FIX}"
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
    form = c.get("form", f"a string, one of {', '.join(FORMS)}")
    if form not in FORMS:
        raise RecognizerError(f"field 'form' must be one of {', '.join(FORMS)}, not {form!r}; {_FIX}")
    names = c.get("states", "a list of at least two state names, in order (binary: positive, negative)")
    if len(names) < 2 or len(names) > MAX_STATES:
        raise RecognizerError(f"field 'states' must name 2 to {MAX_STATES} states, not {len(names)}; {_FIX}")
    for i in range(len(names)):
        c.get(f"states.{i}", "a non-blank string (a state name)")
    if len({n.strip() for n in names}) < len(names):
        raise RecognizerError(f"field 'states' names a state twice ({names!r}); they must differ")
    k = len(names)
    prompts = c.get("prompts", "a list of prompts (text, polarity, state, pair, weight)")
    if not prompts:
        raise RecognizerError(f"field 'prompts' is empty: a recognizer needs at least one prompt; {_FIX}")
    for i in range(len(prompts)):
        _check_prompt(c, f"prompts.{i}", k)
    if not sum(p["weight"] for p in prompts) > 0:
        raise RecognizerError(f"field 'prompts': all weights are 0, so no decision is possible; {_FIX}")
    c.get("decision", "an object with 'rule' and 'threshold'")
    rule = c.get("decision.rule", f"the string {RULES[kind] if k == 2 else RULES_K[kind]!r}")
    if k > 2:
        _check_k_states(c, doc, kind, rule)
    elif kind == "vqa":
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
    if k == 2 and rule not in (RULES[kind], dec.RULES_V1[kind]):
        raise RecognizerError(
            f"field 'decision.rule' must be {RULES[kind]!r} (or schema 1's {dec.RULES_V1[kind]!r}) for a {kind} "
            f"recognizer, not {rule!r}; {_FIX}"
        )
    _check_trust(c)
    c.get("decision.threshold", "a number")
    if kind == "itr" and k == 2:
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
            _check_prompt(c, f"pruning.pruned.{i}", k)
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
# a text model's context is far shorter (CLIP: 77 tokens): scoring checks each prompt's tokens against the model
# (studio.models.base.check_text_context); this cap only bounds a file's size
MAX_PROMPT_CHARS = 1000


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
    if kind == "itr" and not np.any(decode_directions(doc)):
        raise RecognizerError(f"field 'direction' is all zeros: every image would score 0; {_FIX}")


#: The most states a recognizer may name (studio.tuning.objective packs state indices in int8).
MAX_STATES = 127


def _check_k_states(c: _Checker, doc: Mapping[str, Any], kind: str, rule: str) -> None:
    """K > 2 states: the K-state rule, answers counted (not p_yes), one direction per state (ITR)."""
    k = len(doc["states"])
    if rule != RULES_K[kind]:
        raise RecognizerError(
            f"field 'decision.rule' must be {RULES_K[kind]!r} for a {kind} recognizer of {k} states, not "
            f"{rule!r}; {_FIX}"
        )
    if kind == "vqa" and (doc["decision"].get("vqa_score") or "answers") != "answers":
        raise RecognizerError(f"field 'decision.vqa_score' must be 'answers' with {k} states; {_FIX}")
    if kind == "itr":
        dirs = c.get("directions", f"a list of {k} directions, one per state (dtype, byteorder, dim, base64)")
        if len(dirs) != k:
            raise RecognizerError(f"field 'directions' holds {len(dirs)} directions for {k} states; {_FIX}")
        dims = set()
        for i in range(k):
            c.get(f"directions.{i}", "an object (dtype, byteorder, dim, base64)")
            if c.get(f"directions.{i}.dtype", "the string 'float32'") != "float32":
                raise RecognizerError(f"field 'directions.{i}.dtype' must be 'float32'; {_FIX}")
            if c.get(f"directions.{i}.byteorder", "the string 'little'") != "little":
                raise RecognizerError(f"field 'directions.{i}.byteorder' must be 'little'; {_FIX}")
            dim = c.get(f"directions.{i}.dim", "an integer ≥ 1")
            if dim < 1:
                raise RecognizerError(f"field 'directions.{i}.dim' must be at least 1, not {dim}; {_FIX}")
            c.get(f"directions.{i}.base64", "a string (base64 of the little-endian float32 bytes)")
            dims.add(dim)
        if len(dims) > 1:
            raise RecognizerError(f"fields 'directions.*.dim' differ ({sorted(dims)}); {_FIX}")
        decode_directions(doc)
    if "direction" in doc:
        raise RecognizerError(f"field 'direction' is binary only; {k} states have 'directions'; {_FIX}")


def _check_trust(c: _Checker) -> None:
    """Schema 2's calibration, abstention and optional tracking blocks (studio.decision says what they mean)."""
    calibration = c.get("calibration", "an object (method, slope, n, offset) or null", nullable=True)
    k = len(c.doc["states"])
    if calibration is not None and k > 2:
        if c.get("calibration.method", f"the string {st.CALIBRATION_K!r}") != st.CALIBRATION_K:
            raise RecognizerError(
                f"field 'calibration.method' must be {st.CALIBRATION_K!r} with {k} states; {_FIX}"
            )
        if c.get("calibration.slope", "a number ≥ 0 (p = softmax(slope · S))") < 0:
            raise RecognizerError(f"field 'calibration.slope' must be ≥ 0; {_FIX}")
        if c.get("calibration.n", "an integer ≥ 0 (out-of-fold images it was fitted on)") < 0:
            raise RecognizerError(f"field 'calibration.n' must be ≥ 0; {_FIX}")
        extra = sorted(set(calibration) - {"method", "slope", "n"})
        if extra:
            raise RecognizerError(f"field 'calibration.{extra[0]}' is not known with {k} states; {_FIX}")
    elif calibration is not None:
        methods = " or ".join(repr(m) for m in dec.CALIBRATION_METHODS)
        method = c.get("calibration.method", f"a string, {methods}")
        if method not in dec.CALIBRATION_METHODS:
            raise RecognizerError(f"field 'calibration.method' must be {methods}, not {method!r}; {_FIX}")
        if c.get("calibration.slope", "a number ≥ 0 (p = σ(slope · margin + offset))") < 0:
            raise RecognizerError(f"field 'calibration.slope' must be ≥ 0; {_FIX}")
        if c.get("calibration.n", "an integer ≥ 0 (out-of-fold images it was fitted on)") < 0:
            raise RecognizerError(f"field 'calibration.n' must be ≥ 0; {_FIX}")
        if method == dec.OFFSET_METHOD:
            c.get("calibration.offset", f"a number (method {dec.OFFSET_METHOD!r} has one)")
            if not calibration["slope"] > 0:
                raise RecognizerError(
                    f"field 'calibration.slope' must be above 0 with an offset: p would be one value for every "
                    f"image; {_FIX}"
                )
        elif "offset" in calibration:
            raise RecognizerError(
                f"field 'calibration.offset' belongs to method {dec.OFFSET_METHOD!r}; {dec.CALIBRATION_METHOD!r} "
                f"has none (p = 0.5 at margin 0); {_FIX}"
            )
    if (
        c.get(
            "abstain", "an object (half_width, target_error, met, error, coverage, n) or null", nullable=True
        )
        is not None
    ):
        h = c.get("abstain.half_width", "a number in [0, 0.5] (unsure when |p − 0.5| ≤ it)")
        low = st.FLOOR_K if k > 2 else 0  # K > 2: unsure when the top p − 0.5 ≤ it, which may be below 0
        if not low <= h <= 0.5:
            raise RecognizerError(f"field 'abstain.half_width' must lie in [{low:g}, 0.5], not {h}; {_FIX}")
        for key in ("target_error", "error", "coverage"):
            v = c.get(f"abstain.{key}", "a number in [0, 1] or null", nullable=key != "target_error")
            if v is not None and not 0 <= v <= 1:
                raise RecognizerError(f"field 'abstain.{key}' must lie in [0, 1], not {v}; {_FIX}")
        c.get("abstain.met", "a boolean (whether the band's error bound is within its target)")
        if c.get("abstain.n", "an integer ≥ 0 (out-of-fold images it was chosen on)") < 0:
            raise RecognizerError(f"field 'abstain.n' must be ≥ 0; {_FIX}")
        for key in ("bound", "confidence"):
            v = c.get(f"abstain.{key}", "a number in [0, 1] or null", nullable=True)
            if v is not None and not 0 <= v <= 1:
                raise RecognizerError(f"field 'abstain.{key}' must lie in [0, 1], not {v}; {_FIX}")
        if h > 0 and calibration is None:
            raise RecognizerError(
                f"field 'abstain.half_width' is {h} but 'calibration' is null: a band is a band in the calibrated "
                f"p, which this file does not have, so it would be ignored; set half_width 0 (ties only) or add "
                f"the calibration; {_FIX}"
            )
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
