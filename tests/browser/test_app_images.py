"""Images in the browser: upload one image then a zip, label and split with clicks, refusals change nothing."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.browser


def labels_on_disk(root: Path) -> dict[str, tuple[str | None, str]]:
    data = json.loads((root / "labels.json").read_text())
    return {e["file"]: (e["label"], e["split"]) for e in data["images"]}


def snapshot(root: Path) -> tuple[bytes, bytes, list[str]]:
    """Everything an upload could change: both project files and the images folder."""
    return (
        (root / "labels.json").read_bytes(),
        (root / "project.json").read_bytes(),
        sorted(p.name for p in (root / "images").iterdir()),
    )


def test_upload_image_then_zip(make_project, start_server, open_studio, scratch_dir, helpers):
    project = make_project(images=0)
    server = start_server(project.root)
    ui = open_studio(server)

    single = scratch_dir / "kitchen door.png"
    single.write_bytes(helpers.png(1))
    ui.upload(single)
    ui.notification("Added 1 image")
    helpers.wait_until(lambda: "kitchen_door.png" in labels_on_disk(project.root), what="the upload on disk")
    assert labels_on_disk(project.root)["kitchen_door.png"] == (None, "opt")
    ui.card("kitchen_door.png")
    ui.shot("after-one-image")

    archive = scratch_dir / "photos.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        zf.writestr("photos/open/a.png", helpers.png(2))
        zf.writestr("photos/closed/b.png", helpers.png(3))
        zf.writestr("photos/eval/open/c.png", helpers.png(4))
        zf.writestr("photos/open/d.png", helpers.png(5))
        zf.writestr("photos/README.txt", "not an image")
    ui.close_notifications()
    ui.upload(archive)
    ui.notification("Added 4 image(s) from photos.zip; 1 left out")
    ui.notification("README.txt: not an image file")
    on_disk = helpers.wait_until(
        lambda: len(labels_on_disk(project.root)) == 5 and labels_on_disk(project.root)
    )
    assert on_disk["photos_open_a.png"] == ("positive", "opt")
    assert on_disk["photos_closed_b.png"] == ("negative", "opt")
    assert on_disk["photos_eval_open_c.png"] == ("positive", "eval")
    for name in on_disk:
        assert (project.root / "images" / name).is_file()
    ui.card("photos_open_a.png")
    ui.see("D_opt is unbalanced: 2 open vs 1 closed")
    ui.shot("after-zip")


def test_label_split_delete_with_clicks(make_project, start_server, open_studio, helpers):
    project = make_project(images=3)  # img0 open, img1 closed, img2 open
    server = start_server(project.root)
    ui = open_studio(server)
    ui.tab("Images")

    ui.click_in_card("img0.png", "closed")
    helpers.wait_until(
        lambda: labels_on_disk(project.root)["img0.png"] == ("negative", "opt"), what="img0 closed"
    )
    ui.click_in_card("img1.png", "eval")
    helpers.wait_until(
        lambda: labels_on_disk(project.root)["img1.png"] == ("negative", "eval"), what="img1 eval"
    )
    ui.click_in_card("img2.png", "unlabelled")
    helpers.wait_until(
        lambda: labels_on_disk(project.root)["img2.png"] == (None, "opt"), what="img2 unlabelled"
    )
    # The card says what the file says.
    ui.card("img1.png").get_by_text("closed · D_eval").wait_for()
    ui.card("img2.png").get_by_text("unlabelled · D_opt").wait_for()
    ui.shot("labelled")

    ui.click_in_card("img2.png", "Delete (moved to .trash/)")
    helpers.wait_until(
        lambda: "img2.png" not in labels_on_disk(project.root), what="img2 gone from labels.json"
    )
    assert (project.root / ".trash" / "img2.png").is_file(), "a deleted image is moved aside, not destroyed"
    assert not (project.root / "images" / "img2.png").exists()
    ui.page.get_by_text("Trash (1)").click()
    ui.page.get_by_role("button", name="Restore last deleted").click()
    helpers.wait_until(
        lambda: labels_on_disk(project.root).get("img2.png") == (None, "opt"), what="img2 restored"
    )
    assert (project.root / "images" / "img2.png").is_file()
    ui.shot("restored")


def test_refused_files_change_nothing(make_project, start_server, open_studio, scratch_dir, helpers):
    project = make_project(images=2)
    server = start_server(project.root)
    ui = open_studio(server)
    before = snapshot(project.root)

    corrupt = scratch_dir / "broken.png"
    corrupt.write_bytes(helpers.png(7)[:60])  # a PNG cut short
    ui.upload(corrupt)
    ui.notification("Refused: broken.png").get_by_text("not a readable image").wait_for()

    text = scratch_dir / "notes.txt"
    text.write_text("these are my notes, not a photo\n")
    ui.upload(text)
    ui.notification("Refused: notes.txt").get_by_text("notes.txt: not a readable image").wait_for()

    evil = scratch_dir / "evil.zip"
    with zipfile.ZipFile(evil, "w") as zf:
        zf.writestr("good.png", helpers.png(8))
        zf.writestr("../../escape.png", helpers.png(9))
    ui.upload(evil)
    refusal = ui.notification("Refused: evil.zip")
    refusal.get_by_text("'..'").wait_for()
    assert "../../escape.png" in refusal.inner_text()
    ui.shot("refusals")

    assert snapshot(project.root) == before, "a refused upload must change nothing on disk"
    assert not (project.root.parent / "escape.png").exists()
    assert not (project.root / "escape.png").exists()


def test_a_new_project_hides_the_tabs_that_need_images_until_the_first_one_comes(
    make_project, start_server, open_studio, scratch_dir, helpers
):
    """Issue 31 §6: the first screen shows the five steps, the next highlighted, and only the tabs usable yet."""
    project = make_project(images=0)
    ui = open_studio(start_server(project.root))
    ui.see("→ 1. Add images")

    def tab_shown(name: str) -> bool:
        return ui.page.get_by_role("tab", name=name, exact=True).first.is_visible()

    hidden = ("Label", "Scores", "Tuning", "Results")
    helpers.wait_until(lambda: not any(tab_shown(t) for t in hidden), what="the tabs that need images hidden")
    assert all(tab_shown(t) for t in ("Project", "Images", "Prompts", "Model", "Export"))
    single = scratch_dir / "door.png"
    single.write_bytes(helpers.png(7))
    ui.upload(single)
    ui.notification("Added 1 image")
    helpers.wait_until(lambda: all(tab_shown(t) for t in hidden), what="every tab shown once an image is in")
    ui.see("→ 2. Label")
    ui.tab("Label")
    ui.see("image 1 of 1")
