"""The recognizer and runtime modules split along their seams still read as one: every name callers import from
studio.recognizer and studio.runtime.predict is there and is the object of its new home, each new module imports
first in a fresh interpreter (no import cycle), and the robot's runtime loads only the reading side."""

from __future__ import annotations

import inspect
import json
import subprocess
import sys
from pathlib import Path

import pytest

from studio import recognizer as rec
from studio.runtime import predict

REPO = Path(__file__).resolve().parents[1]
RECOGNIZER_PARTS = (
    "studio.recognizer_format",
    "studio.recognizer_migrate",
    "studio.recognizer_validate",
    "studio.recognizer_io",
    "studio.recognizer_build",
    "studio.recognizer_export",
)
RUNTIME_PARTS = ("studio.runtime.scorers", "studio.runtime.stages")


def _public_defined(module_name: str) -> dict[str, object]:
    """The public functions and classes a module defines itself (not the names it imports)."""
    module = sys.modules.get(module_name) or __import__(module_name, fromlist=["_"])
    return {
        name: obj
        for name, obj in vars(module).items()
        if not name.startswith("_")
        and (inspect.isfunction(obj) or inspect.isclass(obj))
        and obj.__module__ == module_name
    }


@pytest.mark.parametrize("part", RECOGNIZER_PARTS)
def test_studio_recognizer_re_exports_every_public_function_and_class_of_its_parts(part):
    for name, obj in _public_defined(part).items():
        assert name in rec.__all__, f"{part}.{name} is not in studio.recognizer.__all__"
        assert getattr(rec, name) is obj, f"studio.recognizer.{name} is not {part}.{name}"


@pytest.mark.parametrize("part", RUNTIME_PARTS)
def test_runtime_predict_re_exports_every_public_function_of_its_parts(part):
    for name, obj in _public_defined(part).items():
        if name.startswith("check_") or name == "shares_from":
            continue  # helpers of Recognizer and RecognizerSet, new names: nobody imported them from predict
        assert name in predict.__all__, f"{part}.{name} is not in studio.runtime.predict.__all__"
        assert getattr(predict, name) is obj


def test_every_name_in_the_all_lists_exists():
    for module in (rec, predict):
        missing = [n for n in module.__all__ if not hasattr(module, n)]
        assert not missing, f"{module.__name__}.__all__ names {missing}, which it does not hold"


def test_the_constants_callers_read_keep_their_values():
    assert rec.SCHEMA_VERSION == 3 and rec.SCHEMA_PATH == REPO / "studio" / "recognizer.schema.json"
    assert rec.SCHEMA_PATH.is_file()
    assert (rec.PRUNE_BELOW, rec.PRUNE_TOLERANCE) == (0.1, 1e-3)
    assert (rec.MAX_N_RAND, rec.MAX_PROMPTS, rec.MAX_PROMPT_CHARS, rec.MAX_FILE_BYTES) == (
        100,
        5000,
        1000,
        20_000_000,
    )
    assert rec.RecognizerError is predict.RecognizerError


@pytest.mark.parametrize("module", [*RECOGNIZER_PARTS, "studio.recognizer", *RUNTIME_PARTS, "studio.runtime"])
def test_each_module_imports_first_in_a_fresh_interpreter(module):
    """A cycle between the parts shows only when the import starts at the wrong one: start at each."""
    done = subprocess.run(
        [sys.executable, "-c", f"import {module}"],
        cwd=REPO,
        env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr[-2000:]


def test_the_runtime_loads_the_reading_side_only():
    """A robot reads, migrates and validates recognizers; building and export stay with the studio."""
    code = (
        "import json, sys, studio.runtime; "
        "print(json.dumps(sorted(m for m in sys.modules if m.startswith(('studio.recognizer', 'studio.runs', "
        "'studio.scores', 'studio.objective', 'studio.evaluate')))))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code],
        cwd=REPO,
        env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    assert json.loads(done.stdout) == [
        "studio.recognizer_format",
        "studio.recognizer_io",
        "studio.recognizer_migrate",
        "studio.recognizer_validate",
    ]
