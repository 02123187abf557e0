"""Behaviour under stress: two tabs editing at once, a kill mid-edit, and the app with no project or a new one."""

from __future__ import annotations

import json

import pytest

from studio.project import load_project

pytestmark = pytest.mark.browser


def entries(root) -> dict[str, tuple[str | None, str]]:
    return {
        e["file"]: (e["label"], e["split"]) for e in json.loads((root / "labels.json").read_text())["images"]
    }


def test_two_tabs_edit_the_same_project(make_project, start_server, open_studio, helpers):
    project = make_project(images=4)  # img0, img2 open; img1, img3 closed
    server = start_server(project.root)
    a, b = open_studio(server), open_studio(server)
    for ui in (a, b):
        ui.tab("Images")
    # Interleaved clicks from both tabs. Each edit is saved and shown in the OTHER tab before that tab clicks: an
    # edit changes the counts above the gallery in both tabs (a line more or less when the balance warning comes or
    # goes), and a click aimed while that shift arrives lands on another button, for a person as for playwright.
    steps = [
        (a, b, "img0.png", "closed", ("negative", "opt"), "closed · D_opt"),
        (b, a, "img1.png", "open", ("positive", "opt"), "open · D_opt"),
        (a, b, "img2.png", "unlabelled", (None, "opt"), "unlabelled · D_opt"),
        (b, a, "img3.png", "eval", ("negative", "eval"), "closed · D_eval"),
    ]
    for ui, other, file, button, saved, shown in steps:
        ui.click_in_card(file, button)
        helpers.wait_until(
            lambda f=file, v=saved: entries(project.root)[f] == v, what=f"{file}: {button} on disk"
        )
        other.card(file).get_by_text(shown).wait_for()  # the other tab's card, updated in place
    assert entries(project.root) == {
        "img0.png": ("negative", "opt"),
        "img1.png": ("positive", "opt"),
        "img2.png": (None, "opt"),
        "img3.png": ("negative", "eval"),
    }, "one tab's edit undid the other's"
    b.see("D_eval: 0 open, 1 closed")  # the header counts, from the other tab's edits
    b.shot("second-tab")
    reloaded = load_project(project.root)
    assert not reloaded.problems


def test_kill_mid_edit_then_reload(make_project, start_server, open_studio, helpers):
    project = make_project(images=4)
    server = start_server(project.root)
    ui = open_studio(server)
    ui.tab("Images")
    ui.click_in_card("img0.png", "eval")
    helpers.wait_until(
        lambda: json.loads((project.root / "labels.json").read_text())["images"][0]["split"] == "eval",
        what="the first edit saved",
    )
    # A burst of edits, and the server is SIGKILLed while they are arriving.
    for i, label in enumerate(["closed", "open", "closed", "unlabelled", "open", "closed"]):
        ui.click_in_card(f"img{1 + i % 3}.png", label)
    server.kill()

    reloaded = load_project(project.root)  # both files parse and validate: no half-written file
    assert not reloaded.problems
    assert sorted(e.file for e in reloaded.images) == ["img0.png", "img1.png", "img2.png", "img3.png"]
    assert reloaded.find("img0.png").split == "eval", "an edit saved before the kill survives it"
    assert not list(project.root.glob(".*.tmp")), "no temporary file is left where the project is read"

    again = start_server(project.root)
    ui2 = open_studio(again)
    ui2.tab("Images")
    ui2.card("img0.png").get_by_text("D_eval").wait_for()
    ui2.shot("after-restart")


def test_scratch_project_and_creating_one(start_server, open_studio, studio_env, tmp_path, helpers):
    server = start_server(None, args=("--data-root", str(tmp_path)))  # where the new project may go
    ui = open_studio(server)
    home = studio_env["STUDIO_HOME"]
    ui.see(f"scratch project in {home}/untitled")
    ui.shot("scratch")

    ui.visible(ui.page.get_by_text("New project", exact=True)).click()
    target = tmp_path / "lights"
    ui.choose("Templates", "light")
    helpers.wait_until(
        lambda: ui.field("Positive state").input_value() == "on", what="the paper's states filled in"
    )
    assert ui.field("Negative state").input_value() == "off"
    ui.field("Name or folder").fill(str(target))
    ui.button("Create and open").click()
    ui.see("Project created")
    created = load_project(target)
    assert (created.positive, created.negative) == ("on", "off")
    assert created.templates("itr"), "the light templates came with it"
    ui.see(f"created {target}")
    ui.shot("created")
