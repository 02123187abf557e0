"""Issues 23 §4 and 24 §4: a file in images/ whose name is not UTF-8 (a camera card, a cp437 unzip) is left out at
open, named with its bytes, and never ends a command or a browser connection. The browser half is in
tests/browser/test_app_names.py."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from studio import imageio
from studio.app.safe import code, esc
from studio.cli import main
from studio.project import ProjectError, create_project, load_project, printable

RAW = b"caf\xe9.png"  # latin-1 "café.png": not UTF-8
SHOWN = "caf\\xe9.png"


def _project(tmp_path: Path) -> Path:
    project = create_project(tmp_path / "p", template="room", model="tiny:itr")
    for i in range(4):
        rgb = np.random.default_rng(i).integers(0, 255, (16, 16, 3), dtype=np.uint8)
        project.add_image(imageio.encode_png(rgb), f"a{i}.png", None if i == 3 else (1 if i % 2 else -1))
    project.save()
    with open(os.fsencode(project.images_dir) + b"/" + RAW, "wb") as fh:
        fh.write(imageio.encode_png(np.full((16, 16, 3), 7, np.uint8)))
    return project.root


def test_the_image_is_left_out_at_open_naming_its_bytes(tmp_path):
    root = _project(tmp_path)
    project = load_project(root)
    assert [e.file for e in project.images] == ["a0.png", "a1.png", "a2.png", "a3.png"]
    [(_, why)] = project.problems
    assert why.startswith(f"images/{SHOWN}: the file name is not UTF-8 (its bytes: b'caf\\xe9.png'")
    why.encode("utf-8")  # sendable and printable as it is


def test_a_save_keeps_the_left_out_file_and_its_entry_and_writes_valid_utf8(tmp_path):
    root = _project(tmp_path)
    project = load_project(root)
    project.set_label("a3.png", 1)
    project.save()
    text = (root / "labels.json").read_bytes().decode("utf-8")
    assert "\\udce9" in text, "the name is written escaped, and the file is still listed"
    assert RAW in os.listdir(os.fsencode(root / "images"))
    again = load_project(root)
    assert len(again.problems) == 1 and again.find("a3.png").label == 1


@pytest.mark.parametrize("command", ["score", "suggest"])
def test_score_and_suggest_go_on_for_the_rest_of_the_project(tmp_path, capsys, command):
    root = _project(tmp_path)
    rc = main([command, str(root), "--model", "tiny:itr", "--cache", str(tmp_path / "cache")])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert SHOWN in err and "not UTF-8" in err
    if command == "suggest":
        assert "1. a3.png" in out


def test_the_apps_escaping_writes_the_bytes_and_a_lone_surrogate_in_project_json_is_refused(tmp_path):
    name = os.fsdecode(RAW)
    assert esc(name) == SHOWN.replace("\\", "\\\\") and code(name) == f"<code>{SHOWN}</code>"
    assert printable("\ud800") == "\\ud800"
    root = create_project(tmp_path / "q").root
    data = json.loads((root / "project.json").read_text())
    data["states"]["positive"] = "op\udce9n"
    (root / "project.json").write_text(json.dumps(data))  # ensure_ascii: the JSON spells \udce9
    with pytest.raises(ProjectError, match=r"holds \\udce9, a lone surrogate"):
        load_project(root)


def test_a_project_folder_whose_own_name_is_not_utf8_is_created_and_opened(tmp_path):
    root = Path(os.fsdecode(os.fsencode(tmp_path) + b"/" + b"caf\xe9"))
    create_project(root)
    assert load_project(root).name == "caf\\xe9"
