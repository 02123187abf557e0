"""The README stays a user's guide that tells the truth about the code it describes.

It is the first thing a newcomer reads, so it must stay short (at most 260 lines: the dated runs and per-run tables
live in docs/benchmarks.md), every module path it names must exist after the code moves (the restructure of
issue 19 moved most of them), and its test command must be the one CI runs (`.ci/run`), so that "the tests pass"
means the same thing to a user and to CI. The benchmark and model pages are checked for paths and module names too:
they give the commands that reproduce each figure, which are only worth something if they still run.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
MAX_LINES = 260
#: The pages whose paths, module names and links are checked (the README and the pages split off it).
PAGES = ("README.md", "docs/benchmarks.md", "docs/models.md")

#: A repository path as prose names it: `studio/tuning/ga.py`, tests/band_rules.py, docs/benchmarks.md, projects/.
#: The look-behind keeps `~/.cache/state-studio/models/` (a user's cache, not this repository) out.
_PATH = re.compile(r"(?<![\w./~-])((?:studio|tests|docs|static|projects)/[\w./-]*)")
#: A dotted module name: `python -m studio.bench.tune`, studio.runtime.tracker.StateTracker.
_DOTTED = re.compile(r"(?<![\w.])(studio(?:\.\w+)+)")
_LINK = re.compile(r"\]\(([^)\s]+)\)")


def _text(page: str) -> str:
    return (REPO / page).read_text(encoding="utf-8")


def named_paths(text: str) -> set[str]:
    """Every repository path the text names, trailing sentence punctuation dropped."""
    return {m.group(1).rstrip(".,;:") for m in _PATH.finditer(text)}


def _top_level_names(module: Path) -> set[str]:
    """What a module defines at its top level (functions, classes, assignments, imports), read without importing."""
    names: set[str] = set()
    for node in ast.parse(module.read_text(encoding="utf-8")).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            names.update(t.id for t in node.targets if isinstance(t, ast.Name))
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names.update((a.asname or a.name).split(".")[0] for a in node.names)
    return names


def dotted_problem(name: str) -> str | None:
    """Why a dotted name like studio.tuning.evaluate.calibrate does not resolve in the source tree, else None.

    The longest prefix that is a package or module must be followed by at most one attribute, defined at that
    module's top level. An all-capitals part (studio.bench.NAME) is a placeholder and ends the check.
    """
    parts = name.split(".")
    if any(p.isupper() for p in parts):
        parts = parts[: next(i for i, p in enumerate(parts) if p.isupper())]
    module: Path | None = None
    i = 1
    while i <= len(parts):
        base = REPO.joinpath(*parts[:i])
        if (base / "__init__.py").is_file():
            module = base / "__init__.py"
        elif base.with_suffix(".py").is_file():
            module = base.with_suffix(".py")
        else:
            break
        i += 1
    rest = parts[i - 1 :]
    if module is None:
        return f"{name}: no module {parts[0]}"
    if not rest:
        return None
    if len(rest) > 1:
        return f"{name}: no module {'.'.join(parts[:i])}"
    if rest[0] not in _top_level_names(module):
        return f"{name}: {module.relative_to(REPO)} defines no {rest[0]}"
    return None


def _slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def ci_commands(script: str) -> list[str]:
    """The commands of .ci/run that are the test run itself, not shell set-up (set, cd, export, comments)."""
    plumbing = ("set ", "cd ", "export ")
    lines = (line.strip() for line in script.splitlines())
    return [line for line in lines if line and not line.startswith("#") and not line.startswith(plumbing)]


def quick_start_commands(text: str) -> list[str]:
    """The one-line fenced commands of the README's Quick start section, in order."""
    section = text.split("\n## Quick start\n", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"^```[^\n]*\n(.*?)^```", section, flags=re.M | re.S)
    return [b.strip() for b in blocks if len(b.strip().splitlines()) == 1]


def test_readme_is_a_short_guide():
    lines = len(_text("README.md").splitlines())
    assert lines <= MAX_LINES, (
        f"README.md has {lines} lines, more than {MAX_LINES}: move measurement runs and caveats to docs/benchmarks.md"
    )


@pytest.mark.parametrize("page", PAGES)
def test_every_path_a_page_names_exists(page):
    paths = named_paths(_text(page))
    assert paths, f"{page} names no repository path: the pattern no longer matches how it writes them"
    missing = sorted(p for p in paths if not (REPO / p).exists())
    assert not missing, f"{page} names paths that do not exist: {missing}"


@pytest.mark.parametrize("page", PAGES)
def test_every_module_name_a_page_gives_resolves(page):
    names = {m.group(1) for m in _DOTTED.finditer(_text(page))}
    problems = sorted(filter(None, map(dotted_problem, names)))
    assert not problems, f"{page}: {problems}"


@pytest.mark.parametrize("page", PAGES)
def test_every_relative_link_a_page_gives_leads_somewhere(page):
    here = (REPO / page).parent
    broken = []
    for target in _LINK.findall(_text(page)):
        if "://" in target:
            continue
        file, _, anchor = target.partition("#")
        path = (here / file) if file else REPO / page
        if not path.is_file():
            broken.append(target)
        elif anchor and anchor not in {
            _slug(h) for h in re.findall(r"^#+ (.+)$", path.read_text(encoding="utf-8"), flags=re.M)
        }:
            broken.append(target)
    assert not broken, f"{page} links nowhere: {broken}"


def test_readme_links_the_benchmarks_and_the_architecture():
    links = set(_LINK.findall(_text("README.md")))
    assert {"docs/benchmarks.md", "docs/architecture.md"} <= {link.partition("#")[0] for link in links}


def test_quick_start_runs_the_app_and_the_test_command_ci_runs():
    ci = ci_commands(_text(".ci/run"))
    assert ci, ".ci/run runs no command"
    assert quick_start_commands(_text("README.md")) == ["make run", *ci], (
        f"README's Quick start must give `make run` and exactly what .ci/run runs: {ci}"
    )
    makefile = _text("Makefile")
    for cmd in ["make run", *ci]:
        target = cmd.split()[1]
        assert re.search(rf"^{re.escape(target)}:", makefile, flags=re.M), (
            f"the Makefile has no `{target}` target"
        )


def test_the_sections_the_lead_rewrites_are_there():
    """The robot, labelling and security sections are edited after other branches merge: each its own heading."""
    headings = re.findall(r"^## (.+)$", _text("README.md"), flags=re.M)
    for name in ("On the robot", "Labelling fast", "Security"):
        assert headings.count(name) == 1, f"README.md needs exactly one `## {name}` section, has {headings}"
