"""Issue 24 §8: an upload batch writes labels.json once, not once per file, and loses nothing when killed before
that write. Speed itself is measured by `python -m studio.bench.uploads`, not asserted here."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from studio import imageio
from studio.app import actions, upload_actions
from studio.app.state import AppState
from studio.project import create_project, load_project

REPO = Path(__file__).resolve().parents[1]


def _png(seed: int) -> bytes:
    return imageio.encode_png(np.random.default_rng(seed).integers(0, 255, (10, 10, 3), dtype=np.uint8))


def _stamp(path: Path) -> tuple[int, int]:
    st = os.stat(path)
    return st.st_ino, st.st_mtime_ns


def test_a_batch_writes_labels_once_at_its_end_and_the_gallery_has_every_file_meanwhile(tmp_path):
    root = create_project(tmp_path / "p").root
    state = AppState()
    actions.open_project(state, root)
    before = _stamp(root / "labels.json")
    for i in range(5):
        prepared = upload_actions.prepare_upload(state, f"f{i}.png", _png(i))
        assert upload_actions.commit_upload(state, prepared, save=False).added == [f"f{i}.png"]
        assert actions.thumb(state, f"f{i}.png").content_hash  # shown from its staged file
    assert _stamp(root / "labels.json") == before, "a file of a batch rewrote labels.json"
    dup = upload_actions.commit_upload(
        state, upload_actions.prepare_upload(state, "again.png", _png(3)), save=False
    )
    assert "already in the project as f3.png" in (dup.error or "")
    assert upload_actions.save_uploads(state)
    assert _stamp(root / "labels.json") != before
    assert [e["file"] for e in json.loads((root / "labels.json").read_text())["images"]] == [
        f"f{i}.png" for i in range(5)
    ]
    assert sorted(os.listdir(root / "images")) == [f"f{i}.png" for i in range(5)]


def test_a_long_batch_is_saved_every_save_every_images(tmp_path, monkeypatch):
    monkeypatch.setattr(upload_actions, "SAVE_EVERY", 3)
    root = create_project(tmp_path / "p").root
    state = AppState()
    actions.open_project(state, root)
    for i in range(4):
        upload_actions.commit_upload(
            state, upload_actions.prepare_upload(state, f"f{i}.png", _png(i)), save=False
        )
    on_disk = [e["file"] for e in json.loads((root / "labels.json").read_text())["images"]]
    assert on_disk == ["f0.png", "f1.png", "f2.png"]


KILLED = """
import os, sys
import numpy as np
from studio import imageio
from studio.app import actions, upload_actions
from studio.app.state import AppState
state = AppState()
actions.open_project(state, sys.argv[1])
for i in range(3):
    png = imageio.encode_png(np.full((10, 10, 3), 40 * i, np.uint8))
    upload_actions.commit_upload(state, upload_actions.prepare_upload(state, f"k{i}.png", png), save=False)
os._exit(0)  # killed before the batch's labels write
"""


def test_a_batch_killed_before_its_labels_write_is_added_at_the_next_open(tmp_path):
    root = create_project(tmp_path / "p").root
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run(
        [sys.executable, "-c", KILLED, str(root)], env=env, capture_output=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert json.loads((root / "labels.json").read_text())["images"] == []
    assert sorted(e.file for e in load_project(root).images) == ["k0.png", "k1.png", "k2.png"]


def test_the_upload_bench_prints_a_row_per_project_size(capsys):
    from studio.bench import uploads

    assert uploads.main(["--files", "3", "--sizes", "2,20"]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.strip()[:1].isdigit()]
    rows = [re.findall(r"\d+(?:\.\d+)?", line) for line in lines]
    assert [r[0] for r in rows] == ["2", "20"] and all(len(r) == 5 for r in rows), lines
