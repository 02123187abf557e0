"""Issue 24 §7: a symbolic link inside a project is followed only where it leads under an allowed folder.

A project folder may come from someone else; a link in it to the user's private photos (or ~/.ssh) must not be read,
scored or shown in the gallery. Allowed: the project itself, the projects folder, $STUDIO_DATA_ROOTS and the app's
`--data-root` folders. Anything else is refused at open, naming the link."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from studio import imageio
from studio.app import actions
from studio.app.state import AppState
from studio.project import ProjectError, create_project, load_project


def _png(seed: int) -> bytes:
    return imageio.encode_png(np.random.default_rng(seed).integers(0, 255, (12, 12, 3), dtype=np.uint8))


@pytest.fixture
def private(tmp_path) -> Path:
    folder = tmp_path / "private"
    folder.mkdir()
    (folder / "holiday.png").write_bytes(_png(1))
    return folder


def _project(tmp_path: Path) -> Path:
    project = create_project(tmp_path / "p")
    project.add_image(_png(0), "a.png", 1, "opt")
    project.save()
    return project.root


def test_an_image_linked_out_of_the_allowed_folders_is_refused_naming_the_link(tmp_path, private):
    root = _project(tmp_path)
    (root / "images" / "b.png").symlink_to(private / "holiday.png")
    project = load_project(root)
    assert [e.file for e in project.images] == ["a.png"]
    [(entry, why)] = project.problems
    assert entry.file == "b.png"
    assert why.startswith("images/b.png: a symbolic link leading to") and str(private / "holiday.png") in why
    assert "outside the folders a project may link into" in why


def test_the_same_link_is_followed_under_a_data_root_or_studio_data_roots(tmp_path, private, monkeypatch):
    root = _project(tmp_path)
    (root / "images" / "b.png").symlink_to(private / "holiday.png")
    assert [e.file for e in load_project(root, data_roots=[private]).images] == ["a.png", "b.png"]
    monkeypatch.setenv("STUDIO_DATA_ROOTS", f"/nonexistent{os.pathsep}{private}")
    assert [e.file for e in load_project(root).images] == ["a.png", "b.png"]


def test_a_link_inside_the_project_is_followed(tmp_path):
    root = _project(tmp_path)
    (root / "extra").mkdir()
    (root / "extra" / "c.png").write_bytes(_png(2))
    (root / "images" / "c.png").symlink_to(root / "extra" / "c.png")
    assert [e.file for e in load_project(root).images] == ["a.png", "c.png"]


def test_an_images_folder_that_is_a_link_out_is_named_for_every_image(tmp_path, private):
    root = _project(tmp_path)
    os.replace(root / "images", tmp_path / "old-images")
    (root / "images").symlink_to(private)
    project = load_project(root)
    assert project.images == []
    assert {e.file: why.split(":")[0] for e, why in project.problems} == {
        "a.png": "images",
        "holiday.png": "images",
    }


def test_a_labels_file_linked_to_another_project_is_refused_at_open(tmp_path):
    root = _project(tmp_path)
    other = create_project(tmp_path / "other").root
    (root / "labels.json").unlink()
    (root / "labels.json").symlink_to(other / "labels.json")
    with pytest.raises(ProjectError, match=r"labels.json: a symbolic link leading to .*other/labels.json"):
        load_project(root)


def test_the_gallery_never_shows_a_linked_private_photo_unless_the_server_allows_its_folder(
    tmp_path, private
):
    root = _project(tmp_path)
    (root / "images" / "b.png").symlink_to(private / "holiday.png")
    state = AppState()
    actions.open_project(state, root)
    assert [e.file for e in state.project.images] == ["a.png"]
    allowed = AppState(data_roots=[private])
    actions.open_project(allowed, root)
    assert [e.file for e in allowed.project.images] == ["a.png", "b.png"]


def test_a_trash_folder_linked_out_of_the_project_receives_no_deleted_image(tmp_path, private):
    root = _project(tmp_path)
    (root / ".trash").symlink_to(private)
    state = AppState()
    actions.open_project(state, root)
    with pytest.raises(ProjectError, match="the studio moves files only inside the project"):
        actions.delete_image(state, "a.png")
    assert sorted(os.listdir(private)) == ["holiday.png"]
    assert (root / "images" / "a.png").read_bytes() == _png(0)
