"""Many files at once: 20 separate files through one file chooser, and files dropped onto the page.

viser's own upload button takes one file; studio.app.viser_patches puts a shim into the page that feeds the files
to it, all at once, and reads each on the server in message order (no file lost or taken twice); the tab sees one
progress line for the batch ("12 of 30") and one notice when all are in.
"""

from __future__ import annotations

import base64
import json
from pathlib import Path

import pytest

pytestmark = pytest.mark.browser


def files_on_disk(root: Path) -> list[str]:
    return [e["file"] for e in json.loads((root / "labels.json").read_text())["images"]]


def test_twenty_files_chosen_at_once_all_arrive_with_one_notice(
    make_project, start_server, open_studio, scratch_dir, helpers
):
    project = make_project(images=0)
    server = start_server(project.root)
    ui = open_studio(server)
    paths = []
    for i in range(20):
        path = scratch_dir / f"photo {i:02d}.png"
        path.write_bytes(helpers.png(200 + i))
        paths.append(str(path))
    ui.tab("Images")
    button = ui.page.get_by_role("button", name="Add an image or a .zip of images")
    button.wait_for()
    chooser = ui.page.locator(f"#file_upload_{button.get_attribute('id')}")
    assert chooser.evaluate("el => el.multiple"), "the shim lets the chooser take many files"
    chooser.set_input_files(paths)
    ui.notification("Added 20 images")
    on_disk = helpers.wait_until(
        lambda: len(files_on_disk(project.root)) == 20 and files_on_disk(project.root)
    )
    assert on_disk == [f"photo_{i:02d}.png" for i in range(20)]  # every file once, in the order chosen
    ui.shot("twenty-files")


def test_files_dropped_on_the_page_are_added(make_project, start_server, open_studio, helpers):
    project = make_project(images=0)
    server = start_server(project.root)
    ui = open_studio(server)
    ui.tab("Prompts")  # dropped anywhere, whatever tab is shown: the page goes to the Images tab
    payload = [(f"dropped{i}.png", base64.b64encode(helpers.png(300 + i)).decode()) for i in range(3)]
    ui.page.evaluate(
        """(files) => {
          const dt = new DataTransfer();
          for (const [name, b64] of files) {
            const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
            dt.items.add(new File([bytes], name, { type: "image/png" }));
          }
          const target = document.elementFromPoint(700, 500) || document.body;
          target.dispatchEvent(new DragEvent("dragover", { dataTransfer: dt, bubbles: true, cancelable: true }));
          target.dispatchEvent(new DragEvent("drop", { dataTransfer: dt, bubbles: true, cancelable: true }));
        }""",
        payload,
    )
    sent = helpers.wait_until(lambda: ui.page.evaluate("window.__studioUploadsSent || 0") >= 3, timeout=20)
    assert sent
    ui.notification("Added 3 images")
    helpers.wait_until(lambda: len(files_on_disk(project.root)) == 3, what="the dropped files on disk")
    assert files_on_disk(project.root) == ["dropped0.png", "dropped1.png", "dropped2.png"]


def test_thirty_files_chosen_at_once_arrive_with_one_progress_line(
    make_project, start_server, open_studio, scratch_dir, helpers
):
    import time

    project = make_project(images=0)
    server = start_server(project.root)
    ui = open_studio(server)
    paths = []
    for i in range(30):
        path = scratch_dir / f"shot{i:02d}.png"
        path.write_bytes(helpers.png(400 + i))
        paths.append(str(path))
    ui.tab("Images")
    button = ui.page.get_by_role("button", name="Add an image or a .zip of images")
    button.wait_for()
    chooser = ui.page.locator(f"#file_upload_{button.get_attribute('id')}")
    started = time.monotonic()
    chooser.set_input_files(paths)
    ui.notification("of 30")  # the one progress line
    while len(files_on_disk(project.root)) < 30:
        shown = ui.page.locator(".mantine-Notification-root").filter(visible=True)
        lines = shown.filter(has_text=" of 30").count()
        assert lines <= 1, "one progress line, not one per file"
        assert shown.filter(has_text="Uploading shot").count() == 0, "no notice per file"
        assert time.monotonic() - started < 120, "the 30 files did not arrive"
        time.sleep(0.25)  # a polling pace that leaves the 2 cores to the upload it watches
    ui.notification("Added 30 images")
    print(
        f"30 files chosen at once: on disk after {time.monotonic() - started:.1f} s"
    )  # a figure, not a test
    assert sorted(files_on_disk(project.root)) == [f"shot{i:02d}.png" for i in range(30)]
    helpers.wait_until(
        lambda: (
            ui.page.locator(".mantine-Notification-root")
            .filter(visible=True)
            .filter(has_text=" of 30")
            .count()
            == 0
        ),
        what="the progress line gone once all are in",
    )
