"""Messages people can read: every notification wholly on screen at common widths, lists kept as lists, each kept
in the tab's Messages log; with the room off the panel has the whole window (no strip of scene)."""

from __future__ import annotations

import zipfile

import pytest

pytestmark = pytest.mark.browser

BOXES_JS = """() => [...document.querySelectorAll('.mantine-Notification-root')].map(n => {
  const r = n.getBoundingClientRect();
  return {left: r.left, right: r.right, top: r.top, bottom: r.bottom};
})"""


def test_notifications_lie_inside_the_window_and_keep_their_lists(
    make_project, start_server, open_studio, scratch_dir, helpers
):
    project = make_project(images=1)
    server = start_server(project.root)
    ui = open_studio(server)
    archive = scratch_dir / "notes.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        for i in range(4):
            zf.writestr(f"notes/readme{i}.txt", "not an image")
    ui.upload(archive)
    refusal = ui.notification("Refused: notes.zip")
    lines = [line for line in refusal.inner_text().splitlines() if "readme" in line]
    assert len(lines) == 4, refusal.inner_text()  # one line per refused file, not one paragraph
    for width in (1280, 1400, 1920):
        ui.page.set_viewport_size({"width": width, "height": 900})
        ui.page.wait_for_function(  # the layout has followed the new width
            f"() => document.querySelector('[role=tablist]').getBoundingClientRect().right > {width - 200}"
        )
        boxes = ui.page.evaluate(BOXES_JS)
        assert boxes, "the refusal is still shown"
        for box in boxes:
            assert 0 <= box["left"] and box["right"] <= width and 0 <= box["top"] and box["bottom"] <= 900, (
                width,
                box,
            )
        x, y = width - 30, 850  # the bottom right corner: the panel's, not a strip of 3D scene
        assert ui.page.evaluate(f"() => !document.elementFromPoint({x}, {y}).closest('canvas')"), width
        ui.shot(f"at-{width}")
    ui.close_notifications()
    ui.page.get_by_text("Messages (", exact=False).first.click()
    ui.see("Refused: notes.zip")  # still there in the log, with the time it came
    assert ui.page.get_by_text("notes/readme3.txt", exact=False).count() >= 1
