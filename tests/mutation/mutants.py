"""The hand-made mutants: (id, file, the text replaced, its replacement, the tests that must catch it, why).

`s-…` are the survivors issue 33 listed (each now has a test named after what it catches); `f-…` is a fresh sample
over the core drawn for issue 33 — one or two mutants per rule that matters (a comparison turned, a check removed,
a constant moved, a branch swapped), with the fastest tests that should catch each. The runner is
tests/mutation/run.py. A mutant whose text no longer matches its file is reported stale: update it.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Mutant:
    id: str
    file: str
    old: str
    new: str
    tests: tuple[str, ...]
    why: str


NODE = "studio/runtime/node.py"
NODE_OUTPUTS = "studio/runtime/node_outputs.py"
TRUST_T = ("tests/test_trust_survivors.py",)

SURVIVORS = [
    Mutant(
        "s-node-stamp-back",
        NODE,
        "                tracked.reset()\n                for ld in progressing.values():",
        "                for ld in progressing.values():",
        (
            "tests/test_node_core_survivors.py::test_a_stamp_that_goes_back_restarts_tracking_instead_of_dropping_every_later_frame",
        ),
        "a stamp going back no longer restarts tracking",
    ),
    Mutant(
        "s-node-unsure-nan",
        NODE_OUTPUTS,
        "    return math.nan if p is None else float(p)",
        "    return 0.0 if p is None else float(p)",
        (
            "tests/test_node_core_survivors.py::test_an_unsure_frame_publishes_nan_not_zero_on_the_probability_topic",
        ),
        "an unsure frame publishes 0.0 instead of NaN",
    ),
    Mutant(
        "s-node-reload-frames",
        NODE,
        "self.tracked = self._assemble(self.tracked.frames)",
        "self.tracked = self._assemble(0)",
        ("tests/test_node_core_survivors.py::test_a_reload_keeps_counting_frames_from_where_it_was",),
        "a reload restarts the frame counter",
    ),
    Mutant(
        "s-node-changed-while-loading",
        NODE,
        "        if _sha256(path) != sha:\n",
        "        if False:\n",
        (
            "tests/test_node_core_survivors.py::test_a_file_changed_while_it_loads_is_refused_and_the_old_one_keeps_running",
        ),
        "a file changed while loading is accepted",
    ),
    Mutant(
        "s-node-digit-name",
        NODE,
        'return out if not out[0].isdigit() else f"r_{out}"',
        "return out",
        ("tests/test_node_core_survivors.py::test_a_name_starting_with_a_digit_becomes_a_legal_ros_name",),
        "a name starting with a digit is used as a ROS name",
    ),
    Mutant(
        "s-node-expected-unsure",
        NODE,
        "max(0.0, 1.0 - float(cov))",
        "0.0",
        (
            "tests/test_node_core_survivors.py::test_diagnostics_expect_the_unsure_share_the_band_left_at_tuning",
        ),
        "diagnostics expect no unsure frames whatever the band",
    ),
    Mutant(
        "s-cache-allow-pickle",
        "studio/scoring/cache.py",
        "return np.load(io.BytesIO(data), allow_pickle=False)",
        "return np.load(io.BytesIO(data), allow_pickle=True)",
        TRUST_T,
        "the cache's .npy reader unpickles object arrays",
    ),
    Mutant(
        "s-cache-linked-folder",
        "studio/scoring/cache.py",
        "            real = os.path.realpath(os.path.join(self._directory, filename))\n"
        "            return real.startswith(os.path.realpath(self._directory) + os.sep)",
        "            return True",
        TRUST_T,
        "a cache value under a folder linked out of the cache is read and deleted",
    ),
    Mutant(
        "s-onnx-external-no-location",
        "studio/models/onnx_files.py",
        '        locations.append("")  # EXTERNAL with no location',
        "        pass  # EXTERNAL with no location",
        TRUST_T,
        "an EXTERNAL tensor without a location is not checked",
    ),
    Mutant(
        "s-journal-too-deep",
        "studio/project/commit.py",
        "    if kinds.get(parts[0]) != len(parts):",
        "    if kinds.get(parts[0]) is None or kinds[parts[0]] > len(parts):",
        TRUST_T,
        "a journal path one folder too deep is accepted",
    ),
    Mutant(
        "s-journal-link",
        "studio/project/commit.py",
        '    if os.path.islink(path):\n        raise _refuse(root, folder, f"its {JOURNAL} is a symbolic link',
        '    if False:\n        raise _refuse(root, folder, f"its {JOURNAL} is a symbolic link',
        TRUST_T,
        "an upload journal that is a link is followed",
    ),
    Mutant(
        "s-gui-hidden",
        "studio/app/gui_guard.py",
        'if getattr(handle, "disabled", False) or not getattr(handle, "visible", True):',
        'if getattr(handle, "disabled", False):',
        TRUST_T,
        "a hidden input accepts values",
    ),
    Mutant(
        "s-gui-colour-fraction",
        "studio/app/gui_guard.py",
        "return _numbers(value, len(handle.value), whole=True, low=0, high=255)",
        "return _numbers(value, len(handle.value), whole=False, low=0, high=255)",
        TRUST_T,
        "a fractional colour value is accepted",
    ),
    Mutant(
        "s-jpeg-scan-limit",
        "studio/imageio.py",
        "MAX_JPEG_SCANS = 64",
        "MAX_JPEG_SCANS = 640",
        TRUST_T,
        "the scan limit's value moved ten times up",
    ),
    Mutant(
        "s-band-first-pass",
        "studio/decision.py",
        "            break\n        promised = i\n",
        "            break\n        promised = i\n        break\n",
        TRUST_T,
        "the promise goes to the first passing band, not the widest",
    ),
]


def _f(id_: str, file: str, old: str, new: str, tests: tuple[str, ...], why: str) -> Mutant:
    return Mutant("f-" + id_, file, old, new, tests, why)


DEC = "studio/decision.py"
DEC_T = ("tests/test_decision.py", "tests/test_trust_calibration.py", "tests/test_trust_survivors.py")
TRK = "studio/runtime/tracker.py"
TRK_T = ("tests/test_tracker.py", "tests/test_tracker_properties.py")
HEALTH = "studio/runtime/node_health.py"
HEALTH_T = (
    "tests/test_node_core.py",
    "tests/test_node_core_survivors.py",
    "-k",
    "unsure_rate or five_seconds or start_up",
)
CACHE_T = ("tests/test_cache_trust.py",)
JRN = "studio/project/commit.py"
JRN_T = ("tests/test_journal_trust.py",)
IMG = "studio/imageio.py"
IMG_T = ("tests/test_decode_budget.py", "tests/test_limits.py", "tests/test_trust_survivors.py")
GUI = "studio/app/gui_guard.py"
GUI_T = ("tests/test_gui_guard.py", "-k", "refusal")
ONNX = "studio/models/onnx_backend.py"
ONNX_T = ("tests/test_onnx_files.py",)
VAL = "studio/recognizer/validate.py"
VAL_T = (
    "tests/test_recognizer.py",
    "tests/test_recognizer_limits.py",
    "tests/test_trust_survivors.py",
    "tests/test_trust.py",
    "-k",
    "validation or document or range or limits or schema or polarity_zero or all_zero or blocks_are_checked",
)
SRC = "studio/runtime/sources.py"
SRC_T = (
    "tests/test_sources.py",
    "tests/test_trust_survivors.py::test_a_raw_image_whose_step_is_shorter_than_a_row_is_refused_by_name",
)
ZIP = "studio/project/zipimport.py"
ZIP_T = ("tests/test_app_state.py", "tests/test_zip_memory.py", "-k", "zip")
OBJ = "studio/tuning/objective.py"
OBJ_T = ("tests/test_objective.py",)

FRESH = [
    # the decision: ties, NaN, the offset's verdict, the band's edge, the Clopper–Pearson promise
    _f(
        "dec-tie-unsure",
        DEC,
        "    if ties_unsure:\n        out[m == 0] = 0",
        "    if False:\n        out[m == 0] = 0",
        DEC_T,
        "a tie is decided instead of unsure",
    ),
    _f(
        "dec-nan",
        DEC,
        "    out[np.isnan(m)] = 0\n    return out",
        "    return out",
        DEC_T,
        "NaN margins get a verdict",
    ),
    _f(
        "dec-offset-verdict",
        DEC,
        "shifted = calibration is not None and calibration.offset != 0.0",
        "shifted = False",
        DEC_T,
        "with an offset the verdict follows the margin, not p",
    ),
    _f(
        "dec-band-edge",
        DEC,
        "return np.abs(np.asarray(p, dtype=np.float64) - 0.5) <= self.half_width",
        "return np.abs(np.asarray(p, dtype=np.float64) - 0.5) < self.half_width",
        DEC_T,
        "a p exactly on the band's edge is answered",
    ),
    _f(
        "dec-cp-alpha",
        DEC,
        "    alpha = 1.0 - confidence\n",
        "    alpha = confidence\n",
        DEC_T,
        "the bound at the wrong tail",
    ),
    _f(
        "dec-answers-ceil",
        DEC,
        "return math.ceil(math.log(1.0 - confidence) / math.log1p(-target_error) - 1e-9)",
        "return math.floor(math.log(1.0 - confidence) / math.log1p(-target_error) - 1e-9)",
        DEC_T,
        "44 answers taken to promise 5 % at 90 %",
    ),
    _f(
        "dec-firth",
        DEC,
        "firth = 0.5 * float(np.dot(w * (1.0 - 2.0 * p), m3)) / info if info > 0 else 0.0",
        "firth = 0.0",
        DEC_T,
        "the calibration without Firth's correction",
    ),
    _f(
        "dec-band-need",
        DEC,
        "        if need is None or k < need:\n",
        "        if need is None or k < need - 5:\n",
        DEC_T,
        "a promise from fewer than 45 answers",
    ),
    _f(
        "dec-aim-expected",
        DEC,
        "worse = max(e / k, float(np.mean(expected[conf > h])))",
        "worse = e / k",
        DEC_T,
        "the aimed band ignores what p expects",
    ),
    # the tracker: hysteresis, the dwell, unsure frames, backdating
    _f(
        "trk-leave-at-half",
        TRK,
        "            return -1 if s <= st.p_low else 1",
        "            return -1 if s < 0.5 else 1",
        TRK_T,
        "the positive state is left at one half, not p_low",
    ),
    _f("trk-min-frames", TRK, "MIN_FRAMES = 2", "MIN_FRAMES = 1", TRK_T, "one frame can change the state"),
    _f(
        "trk-dwell-slack",
        TRK,
        "run.held < self.settings.min_dwell_s - DWELL_SLACK_S",
        "run.held < self.settings.min_dwell_s",
        TRK_T,
        "1.9 − 1.4 s misses a 0.5 s dwell",
    ),
    _f(
        "trk-unsure-breaks",
        TRK,
        "        if p is None:  # unsure: no evidence either way, the run (if any) neither grows nor breaks\n"
        "            return None",
        "        if p is None:  # unsure: no evidence either way, the run (if any) neither grows nor breaks\n"
        "            self._run = None\n            return None",
        TRK_T,
        "an unsure frame ends a run",
    ),
    _f(
        "trk-no-backdate",
        TRK,
        "self._run = _Run(side, streak.t, streak.frame, list(streak.evidence))",
        "self._run = _Run(side, t, index, [row])",
        TRK_T,
        "the event is not backdated to its evidence",
    ),
    _f(
        "trk-old-side",
        TRK,
        "if side == 0 or side == self.side or _verdict(p) == -side:",
        "if side == 0 or side == self.side:",
        TRK_T,
        "a frame on the old side no longer ends a run",
    ),
    _f(
        "trk-credit",
        TRK,
        "self._run.held += t - self._credit_from",
        "self._run.held += 2 * (t - self._credit_from)",
        TRK_T,
        "held time credited twice",
    ),
    # the node's health
    _f(
        "nh-slack",
        HEALTH,
        "UNSURE_SLACK = 0.10",
        "UNSURE_SLACK = 0.20",
        HEALTH_T,
        "the unsure warning comes late",
    ),
    _f(
        "nh-min-frames",
        HEALTH,
        "and len(self.unsure) >= UNSURE_MIN_FRAMES",
        "and len(self.unsure) >= 0",
        HEALTH_T,
        "a few unsure frames at start-up warn",
    ),
    _f(
        "nh-no-frame",
        HEALTH,
        "NO_FRAME_WARN_S = 5.0",
        "NO_FRAME_WARN_S = 6.0",
        HEALTH_T,
        "no frame for 5 s does not warn",
    ),
    # the score cache
    _f(
        "cache-key-type",
        "studio/scoring/cache.py",
        '            if type(key) is not str:\n                raise TypeError(f"score cache keys',
        '            if False:\n                raise TypeError(f"score cache keys',
        CACHE_T,
        "a non-string key is pickled",
    ),
    _f(
        "cache-old-not-cleared",
        "studio/scoring/cache.py",
        "        store.clear()\n    store.set(FORMAT_KEY, FORMAT)",
        "    store.set(FORMAT_KEY, FORMAT)",
        CACHE_T,
        "an older pickled cache is kept",
    ),
    # the journals
    _f(
        "jrn-absolute",
        JRN,
        '    if os.path.isabs(rel):\n        return "is an absolute path"\n',
        "",
        JRN_T,
        "an absolute path is not named as one",
    ),
    _f(
        "jrn-outside",
        JRN,
        "if folder != real_root and not folder.is_relative_to(real_root):",
        "if False:",
        JRN_T,
        "a path through a linked folder outside the project is accepted",
    ),
    _f(
        "jrn-staged-link",
        JRN,
        '        if os.path.islink(path):\n            raise _refuse(root, folder, f"{staged!r} is a symbolic link',
        '        if False:\n            raise _refuse(root, folder, f"{staged!r} is a symbolic link',
        JRN_T,
        "a staged file that is a link is moved in",
    ),
    _f(
        "jrn-dotdot",
        JRN,
        'if any(p in ("", ".", "..") for p in parts):',
        'if any(p in ("", ".") for p in parts):',
        JRN_T,
        "'..' in a journal path is accepted",
    ),
    # decode budgets
    _f(
        "img-pixels",
        IMG,
        "    if w * h > MAX_PIXELS:",
        "    if w * h > 2 * MAX_PIXELS:",
        IMG_T,
        "twice the pixel cap gets through",
    ),
    _f(
        "img-aspect",
        IMG,
        "max(w, h) > MAX_ASPECT * min(w, h)",
        "max(w, h) > 2 * MAX_ASPECT * min(w, h)",
        IMG_T,
        "a 40:1 strip gets through",
    ),
    _f(
        "img-file-bytes",
        IMG,
        "    if len(data) > MAX_FILE_BYTES:\n        raise ImageError(",
        "    if False:\n        raise ImageError(",
        IMG_T,
        "a file over 50 MB is read",
    ),
    _f(
        "img-components",
        IMG,
        "if components > MAX_COMPONENTS:",
        "if components > MAX_COMPONENTS + 1:",
        IMG_T,
        "a JPEG 2000 of 5 components is decoded",
    ),
    # the GUI guard
    _f(
        "gui-only-value",
        GUI,
        'if not isinstance(updates, dict) or set(updates) != {"value"}:',
        'if not isinstance(updates, dict) or "value" not in updates:',
        GUI_T,
        "an update with more than a value gets through",
    ),
    _f(
        "gui-grid",
        GUI,
        "    return abs(k - round(k)) <= GRID_TOLERANCE",
        "    return True",
        GUI_T,
        "a slider value off its steps",
    ),
    _f(
        "gui-text-limit",
        GUI,
        "    if len(value) > limit:",
        "    if len(value) > limit + 1:",
        GUI_T,
        "one character over the text limit",
    ),
    _f(
        "gui-bool-number",
        GUI,
        "    if isinstance(value, bool) or not isinstance(value, int | float):",
        "    if not isinstance(value, int | float):",
        GUI_T,
        "true taken for the number 1",
    ),
    # ONNX external data
    _f(
        "onnx-uncovered",
        ONNX,
        "        if expect is not None and name not in expect:",
        "        if False:",
        ONNX_T,
        "external data the checksums do not cover is loaded",
    ),
    _f(
        "onnx-sha",
        ONNX,
        "            if have != expect[name]:",
        "            if False:",
        ONNX_T,
        "changed external data is loaded",
    ),
    # the recognizer file
    _f(
        "val-polarity",
        VAL,
        "    if pol not in (1, -1):",
        "    if pol not in (1, -1, 0):",
        VAL_T,
        "a prompt of polarity 0",
    ),
    _f("val-weight", VAL, "    if not 0 <= w <= 1:", "    if not 0 <= w:", VAL_T, "a weight above 1"),
    _f(
        "val-all-zero",
        VAL,
        '    if not sum(p["weight"] for p in prompts) > 0:',
        "    if False:",
        VAL_T,
        "all weights 0",
    ),
    _f(
        "val-half-width",
        VAL,
        "        if not low <= h <= 0.5:",
        "        if not low <= h:",
        VAL_T,
        "a band wider than one half",
    ),
    # image messages
    _f(
        "src-step",
        SRC,
        "if height <= 0 or width <= 0 or step < width * channels or buf.size < height * step:",
        "if height <= 0 or width <= 0 or buf.size < height * step:",
        SRC_T,
        "a step shorter than a row",
    ),
    _f(
        "src-bgr",
        SRC,
        "        return np.ascontiguousarray(img[..., ::-1])",
        "        return np.ascontiguousarray(img)",
        SRC_T,
        "bgr8 read as rgb8",
    ),
    # zip uploads
    _f(
        "zip-dotdot",
        ZIP,
        'if any(p == ".." for p in norm.split("/")):',
        "if False:",
        ZIP_T,
        "a member with '..' is extracted",
    ),
    _f(
        "zip-link",
        ZIP,
        "    if mode and stat.S_ISLNK(mode):",
        "    if False:",
        ZIP_T,
        "a symbolic-link member",
    ),
    # the objective
    _f(
        "obj-count",
        OBJ,
        "return float(np.count_nonzero(out[:nv] > 0)) + float(out[nv] / den)",
        "return float(np.count_nonzero(out[:nv] >= 0)) + float(out[nv] / den)",
        OBJ_T,
        "E counts a tie as right",
    ),
    _f(
        "obj-ties",
        OBJ,
        "return dec.decide_margins(self.margins(weights), ties_unsure=True)",
        "return dec.decide_margins(self.margins(weights), ties_unsure=False)",
        OBJ_T,
        "a tie counted as the negative state",
    ),
]


MUTANTS = SURVIVORS + FRESH  # the runner adds the second sample (tests/mutation/mutants_g.py)
