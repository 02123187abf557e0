"""The package as a user installs it: a real wheel in a fresh venv finds the twelve shipped projects by name, and the
extras split the robot's install from the model libraries."""

from __future__ import annotations

import json
import os
import shutil
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
MODEL_LIBS = ("torch", "torchvision", "open_clip_torch", "transformers")


def _tracked_projects() -> list[str]:
    out = subprocess.run(
        ["git", "ls-files", "projects/*/project.json"], cwd=REPO, capture_output=True, text=True, check=True
    )
    return sorted(Path(line).parent.name for line in out.stdout.split())


def _source_copy(dest: Path) -> Path:
    """The files git would commit (tracked, or new and not ignored): no build/, runs/, exports/ or demo leak in."""
    out = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=REPO,
        capture_output=True,
        check=True,
    )
    for name in filter(None, out.stdout.decode().split("\0")):
        src = REPO / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)
    return dest


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """A wheel built by pip from a clean copy of the checkout, installed (not editable) into a fresh venv that sees
    this venv's packages (numpy, torch, ...) through a .pth file, so nothing is downloaded."""
    pytest.importorskip("setuptools")  # the [test] extra installs it: the build runs without isolation
    tmp = tmp_path_factory.mktemp("wheel")
    src = _source_copy(tmp / "src")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "-q",
            "--no-deps",
            "--no-build-isolation",
            "-w",
            tmp / "dist",
            src,
        ],
        check=True,
        capture_output=True,
        timeout=600,
    )
    (wheel,) = (tmp / "dist").glob("state_studio-*.whl")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", venv], check=True, timeout=120)
    python = venv / "bin" / "python"
    out = subprocess.run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    )
    Path(out.stdout.strip(), "shared-venv.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    # --ignore-installed: the shared .pth (or a PYTHONPATH naming a checkout with its egg-info) shows pip the
    # checkout's own install of state-studio, and pip would skip the wheel as "already satisfied"
    subprocess.run(
        [
            *(sys.executable, "-m", "pip", "--python", python, "install", "-q"),
            *("--no-deps", "--no-index", "--ignore-installed", wheel),
        ],
        check=True,
        capture_output=True,
        timeout=300,
        env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"},
    )
    return wheel, venv, tmp


def _run_installed(venv: Path, cwd: Path, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "STUDIO_PROJECTS")}
    return subprocess.run(
        [venv / "bin" / "studio", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600
    )


@pytest.mark.slow
def test_the_wheel_ships_exactly_the_shipped_projects(installed):
    wheel, _, _ = installed
    names = zipfile.ZipFile(wheel).namelist()
    shipped = sorted(
        n.split("/")[2] for n in names if n.startswith("studio/projects/") and n.endswith("project.json")
    )
    # the paper's twelve, door_ajar (K = 3) and door_opening (continuous)
    assert shipped == _tracked_projects() and len(shipped) == 14
    assert not [
        n for n in names if "/runs/" in n or "/exports/" in n or n.startswith("studio/projects/demo/")
    ]
    assert "studio/recognizer/schema.json" in names and "studio/paper_templates.json" in names


@pytest.mark.slow
def test_the_wheel_ships_every_module_of_the_checkout(installed):
    """A module added by a split (studio/recognizer_*.py, studio/runtime/stages.py) is in the wheel: setup.py
    finds packages, not files, so a folder without __init__.py would be left out silently."""
    wheel, _, _ = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    out = subprocess.run(  # the files the wheel was built from (_source_copy)
        ["git", "ls-files", "--cached", "--others", "--exclude-standard", "studio/*.py"],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=True,
    )
    modules = set(out.stdout.split())
    assert "studio/runtime/stages.py" in modules and "studio/tuning/export.py" in modules
    assert not sorted(modules - names), "modules of the checkout missing from the wheel"


@pytest.mark.slow
def test_an_installed_wheel_exports_a_shipped_project_by_name(installed):
    _, venv, tmp = installed
    where = subprocess.run(
        [
            venv / "bin" / "python",
            "-c",
            "import studio, studio.project as p; print(studio.__file__); "
            "print(p.resolve_project('refrigerator'))",
        ],
        cwd=tmp,
        env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"},
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    assert where[0].startswith(str(venv)) and not where[0].startswith(
        str(REPO)
    )  # the wheel, not the checkout
    assert where[1] == str(Path(where[0]).parent / "projects" / "refrigerator")
    out = tmp / "fridge.json"
    proc = _run_installed(
        venv, tmp, "export", "refrigerator", "--setting", "all", "--model", "tiny:itr", "-o", str(out)
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads(out.read_text())
    assert doc["kind"] == "itr" and doc["model"]["spec"] == "tiny:itr"
    assert doc["model_card"]["project"] == "refrigerator"


def test_the_robot_install_needs_no_model_library():
    tomllib = pytest.importorskip("tomllib")
    meta = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    base = " ".join(meta["dependencies"])
    assert not [lib for lib in MODEL_LIBS if lib in base]
    extras = meta["optional-dependencies"]
    assert sorted(r.split(">")[0].split("<")[0] for r in extras["torch"]) == sorted(MODEL_LIBS)
    assert extras["onnx"] and all(r.startswith("onnxruntime") for r in extras["onnx"])
    assert "state-studio[torch]" in extras["studio"]
    assert {"onnx", "onnxscript"} <= {r.split(">")[0] for r in extras["studio"]}
