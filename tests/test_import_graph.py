"""The import graph is one-way: images → project and prompts → models → scores → tuning → recognizer → runtime,
with the app, the CLI, the simulator and the benches on top. A module that imports a later stage (even inside a
function) ties an early stage to the extras of a later one: the robot's runtime would need the tuning's libraries,
or a model backend would break when the recognizer format changes. Read from the source (every import statement,
lazy ones too), so no module has to be imported to be checked.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

STUDIO = Path(__file__).resolve().parents[1] / "studio"

#: Each stage's modules by prefix; the longest prefix that matches decides (studio.recognizer_* is the recognizer).
STAGES: list[tuple[str, tuple[str, ...]]] = [
    (
        "foundation",
        ("studio", "studio.atomic", "studio.imageio", "studio.augment", "studio.commit", "studio.decision"),
    ),
    ("project", ("studio.prompts", "studio.project_format", "studio.project", "studio.zipimport")),
    ("models", ("studio.models",)),
    ("scores", ("studio.scores", "studio.scores_ray")),
    (
        "tuning",
        (
            "studio.objective",
            "studio.ga",
            "studio.ga_fast",
            "studio.tuning",
            "studio.runs",
            "studio.evaluate",
            "studio.active",
            "studio.labelling",
        ),
    ),
    ("recognizer", ("studio.recognizer",)),
    ("runtime", ("studio.runtime",)),
    ("top", ("studio.app", "studio.cli", "studio.sim", "studio.bench", "studio.__main__")),
]


def stage_of(module: str) -> int | None:
    best: tuple[int, int] | None = None
    for rank, (_, prefixes) in enumerate(STAGES):
        for prefix in prefixes:
            hit = module == prefix or module.startswith(prefix + ".")
            hit = hit or (prefix == "studio.recognizer" and module.startswith("studio.recognizer_"))
            if hit and (best is None or len(prefix) > best[1]):
                best = (rank, len(prefix))
    return None if best is None else best[0]


def module_name(path: Path) -> str:
    parts = path.relative_to(STUDIO.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(source: str) -> list[tuple[str, int]]:
    """(studio module imported, line) for every absolute import of a studio module in the source."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names if a.name.startswith("studio")]
        elif (
            isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("studio")
        ):
            out.append((node.module, node.lineno))
            # `from studio import recognizer` imports the module studio.recognizer
            out += [(f"{node.module}.{a.name}", node.lineno) for a in node.names if node.module == "studio"]
    return out


def backward_imports(source: str, module: str) -> list[str]:
    here = stage_of(module)
    bad = []
    for target, line in imports_of(source):
        there = stage_of(target)
        if here is not None and there is not None and there > here:
            bad.append(f"{module} ({STAGES[here][0]}) imports {target} ({STAGES[there][0]}), line {line}")
    return bad


MODULES = sorted(STUDIO.rglob("*.py"))


def test_every_module_has_a_stage():
    assert [module_name(p) for p in MODULES if stage_of(module_name(p)) is None] == []


@pytest.mark.parametrize("path", MODULES, ids=module_name)
def test_no_module_imports_a_later_stage(path):
    assert backward_imports(path.read_text(), module_name(path)) == []


def test_the_check_sees_a_lazy_backward_import():
    """What the check is for, on the case it caught: a model backend reaching into the recognizer in a function."""
    source = "def attach():\n    from studio.recognizer import RecognizerError\n"
    assert backward_imports(source, "studio.models.onnx_export") == [
        "studio.models.onnx_export (models) imports studio.recognizer (recognizer), line 2"
    ]
    assert backward_imports("from studio import runtime\n", "studio.scores") != []
    assert backward_imports("from studio.models import create_scorer\n", "studio.runtime.predict") == []
