"""Prompts and the model in the browser: live preview counts, errors shown in place without losing the text."""

from __future__ import annotations

import json

import pytest

pytestmark = pytest.mark.browser


def templates_on_disk(root, kind: str) -> list[str]:
    return json.loads((root / "project.json").read_text())["templates"][kind]


def test_template_edit_changes_count_and_errors_keep_text(make_project, start_server, open_studio, helpers):
    project = make_project(images=0)  # the paper's room templates: 20 VQA prompts
    server = start_server(project.root)
    ui = open_studio(server)
    ui.tab("Prompts")
    itr_tab = ui.page.get_by_role("tab", name="ITR", exact=True)
    itr_tab.wait_for()
    assert itr_tab.get_attribute("aria-selected") == "true"  # a tiny:itr project opens on its kind's tab
    ui.page.get_by_role("tab", name="VQA", exact=True).click()
    ui.see("20 prompts")

    box = ui.textbox("VQA templates")
    box.fill("Is the {kitchen, bedroom, } door [open, closed]?")
    ui.see("6 prompts")
    ui.see("Is the kitchen door open?")
    helpers.wait_until(
        lambda: (
            templates_on_disk(project.root, "vqa") == ["Is the {kitchen, bedroom, } door [open, closed]?"]
        ),
        what="the new template in project.json",
    )
    ui.shot("six-prompts")

    broken = "Is the {kitchen, bedroom door [open, closed]?"
    box.fill(broken)
    ui.see("unbalanced braces")
    shown = ui.visible(ui.page.locator("pre", has_text="unbalanced braces")).inner_text()
    assert "^" in shown and broken in shown, shown
    caret_line = [line for line in shown.splitlines() if line.strip() == "^"][0]
    template_line = [line for line in shown.splitlines() if broken in line][0]
    assert template_line[caret_line.index("^")] == "{", "the caret points at the brace that is never closed"
    assert box.input_value() == broken, "the text with the error stays in the box"
    # The project keeps the last templates that expand.
    assert templates_on_disk(project.root, "vqa") == ["Is the {kitchen, bedroom, } door [open, closed]?"]
    ui.shot("template-error")

    box.fill("Is the {kitchen, bedroom, } door [open, closed]?\nIs the door [open, closed] now?")
    ui.see("8 prompts")
    helpers.wait_until(lambda: len(templates_on_disk(project.root, "vqa")) == 2, what="two templates saved")


def test_extra_prompts_and_a_second_tab_sees_them(make_project, start_server, open_studio, helpers):
    project = make_project(images=0)
    server = start_server(project.root)
    first, second = open_studio(server), open_studio(server)
    for ui in (first, second):
        ui.tab("Prompts")
        ui.page.get_by_role("tab", name="ITR", exact=True).click()
    # the room ITR template: 20 prompts
    second.see("20 prompts")

    first.visible(first.page.get_by_text("Extra prompts", exact=True)).click()
    first.textbox("Prompt").fill("a wide open doorway")
    first.button("Add extra prompt").click()
    helpers.wait_until(
        lambda: (
            json.loads((project.root / "project.json").read_text())["extra_prompts"]["itr"]
            == [{"text": "a wide open doorway", "polarity": 1}]
        ),
        what="the extra prompt in project.json",
    )
    second.see("21 prompts")
    second.see("a wide open doorway")

    # The same text for the other state is refused, and says why; nothing changes.
    first.textbox("Prompt").fill("a wide open doorway")
    first.choose("Polarity", "-1 closed")
    first.button("Add extra prompt").click()
    first.notification("Not done").get_by_text("already there").wait_for()
    assert len(json.loads((project.root / "project.json").read_text())["extra_prompts"]["itr"]) == 1
    second.shot("extra-prompt-seen-by-second-tab")


def test_model_without_weights_still_starts(make_project, start_server, open_studio, helpers):
    project = make_project(images=1, model="openclip:ViT-H-14/laion2b_s32b_b79k")
    server = start_server(project.root)
    ui = open_studio(server)
    ui.tab("Model")
    ui.see("No weights for this model on this machine", timeout=60_000)
    ui.see("What to do:")
    ui.shot("no-weights")

    ui.choose("Model", "tiny:itr")
    ui.button("Use this model for the project").click()
    helpers.wait_until(
        lambda: json.loads((project.root / "project.json").read_text())["model"] == "tiny:itr",
        what="the model saved",
    )
    ui.see("random weights — figures mean nothing")
    ui.shot("tiny-chosen")
