"""Two browser tabs side by side: each has its own cursor and undo, and the keys act only where one looks."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytestmark = pytest.mark.browser


def labels_on_disk(root: Path) -> dict[str, str | None]:
    return {e["file"]: e["label"] for e in json.loads((root / "labels.json").read_text())["images"]}


def shown_file(ui) -> str:
    """The file name the tab's Label view shows (its first bold line: "**img7.png** · image 8 of 40 ...")."""
    text = ui.visible(ui.page.get_by_text("of 40 ·")).inner_text()
    return text.split("·")[0].strip()


def test_two_tabs_label_forty_images_interleaved_each_on_its_own_image(
    make_project, start_server, open_studio, helpers
):
    project = make_project(images=40)
    for e in project.images:
        e.label = None
    project.save()
    server = start_server(project.root)
    a, b = open_studio(server), open_studio(server)
    for ui in (a, b):
        ui.tab("Label")
        ui.see("image 1 of 40")
    b.page.keyboard.press("ArrowRight")  # B starts one image on: the two cursors never meet
    b.see("image 2 of 40")
    a.see("image 1 of 40")  # A's cursor did not follow B's
    want: dict[str, int] = {}
    for _ in range(20):
        for ui, key in ((a, "1"), (b, "2")):
            file = shown_file(ui)
            ui.page.keyboard.press(key)
            want[file] = 1 if key == "1" else -1
            ui.page.keyboard.press("ArrowRight")  # skip the image the other tab labels next
            n = int(file.removeprefix("img").removesuffix(".png"))
            ui.see(f"image {min(n + 3, 40)} of 40")  # this tab moved two on, from the image it showed
    names = {1: "positive", -1: "negative"}
    expected = {f: names[v] for f, v in want.items()}
    assert len(expected) == 40
    helpers.wait_until(lambda: labels_on_disk(project.root) == expected, timeout=60, what="40 labels")
    # U in B undoes B's last label, not A's
    last_b = [f for f, v in want.items() if v == -1][-1]
    b.page.keyboard.press("U")
    helpers.wait_until(lambda: labels_on_disk(project.root)[last_b] is None, what="B's undo")
    assert sum(v is None for v in labels_on_disk(project.root).values()) == 1


def test_a_label_key_on_the_tuning_tab_changes_nothing(make_project, start_server, open_studio, helpers):
    project = make_project(images=4)
    server = start_server(project.root)
    ui = open_studio(server)
    ui.tab("Label")
    ui.see("image 1 of 4")
    before = labels_on_disk(project.root)
    ui.tab("Tuning")
    ui.page.keyboard.press("0")  # would unlabel image 1 and move on, were it let through
    ui.page.keyboard.press("ArrowRight")
    assert ui.page.evaluate("window.__studioKeysHeld") == 2  # the page held both keys back
    ui.tab("Label")
    ui.page.keyboard.press("ArrowRight")  # after a tab click the arrows move images (not tabs)
    ui.see("image 2 of 4")  # keys are applied in order: had 0 or → gone through, this would be image 3 or 4
    assert labels_on_disk(project.root) == before
    ui.page.keyboard.press("?")
    ui.see("this list (Esc closes it)")
    ui.page.keyboard.press("Escape")


def test_undo_after_a_delete_restores_the_file(make_project, start_server, open_studio, helpers):
    project = make_project(images=3)
    server = start_server(project.root)
    ui = open_studio(server)
    ui.tab("Label")
    ui.page.keyboard.press("2")  # an earlier label edit: U must not undo this one first
    helpers.wait_until(lambda: labels_on_disk(project.root)["img0.png"] == "negative", what="the label")
    ui.tab("Images")
    ui.click_in_card("img1.png", "Delete (moved to .trash/)")
    helpers.wait_until(lambda: "img1.png" not in labels_on_disk(project.root), what="img1 deleted")
    ui.page.keyboard.press("U")
    helpers.wait_until(lambda: labels_on_disk(project.root).get("img1.png") == "negative", what="img1 back")
    assert (project.root / "images" / "img1.png").is_file()
    assert labels_on_disk(project.root)["img0.png"] == "negative", (
        "the undo took back the delete, not the label"
    )
    ui.page.keyboard.press("Control+Shift+Z")  # redo: deleted again
    helpers.wait_until(lambda: "img1.png" not in labels_on_disk(project.root), what="the redo")
