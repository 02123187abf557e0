"""Two people, one project, no lost work (issue 31 §2): two browser contexts type in the same prompt box at once,
with no gap; every key of both ends on disk and both boxes equal the file once still (studio.app.text_merge)."""

from __future__ import annotations

import json

import pytest

pytestmark = pytest.mark.browser

START = ["Is the door [open, closed]?", "Is it [open, closed]?"]


def templates_on_disk(root) -> list[str]:
    return json.loads((root / "project.json").read_text())["templates"]["vqa"]


def test_two_tabs_typing_in_one_prompt_box_at_once_keep_every_key(
    make_project, start_server, open_studio, helpers
):
    project = make_project(images=0, template=None)
    project.vqa_templates[:] = START
    project.save()
    server = start_server(project.root)
    first, second = open_studio(server), open_studio(server)
    boxes = []
    for ui in (first, second):
        ui.tab("Prompts")
        ui.page.get_by_role("tab", name="VQA", exact=True).click()
        box = ui.textbox("VQA templates")
        box.wait_for()
        boxes.append(box)
    # the first types at the end of line 1, the second at the end of line 2
    boxes[0].click()
    boxes[0].press("Control+Home")
    boxes[0].press("End")
    boxes[0].press("ArrowLeft")  # before the "?"
    boxes[1].click()
    boxes[1].press("Control+End")
    boxes[1].press("ArrowLeft")
    keys = 12
    # playwright's sync API drives one page at a time: the two type alternately, key by key, without waiting for
    # the server between keys — it hears them interleaved, as from two people typing at once
    for _ in range(keys):
        boxes[0].press("a", no_wait_after=True)
        boxes[1].press("b", no_wait_after=True)
    want = [START[0][:-1] + "a" * keys + "?", START[1][:-1] + "b" * keys + "?"]
    helpers.wait_until(lambda: templates_on_disk(project.root) == want, timeout=30, what="every key on disk")
    text = "\n".join(want)
    helpers.wait_until(
        lambda: boxes[0].input_value() == text and boxes[1].input_value() == text,
        timeout=10,
        what="both boxes equal to the file",
    )
    first.see("saved")
    second.shot("merged")


def test_a_label_another_tab_just_set_is_marked_and_overwriting_it_is_said_in_both_undoable_there(
    make_project, start_server, open_studio, helpers
):
    project = make_project(images=4)
    for e in project.images:
        e.label = None
    project.save()
    server = start_server(project.root)
    first, second = open_studio(server), open_studio(server)
    for ui in (first, second):
        ui.tab("Label")
        ui.see("image 1 of 4")
        ui.page.locator("body").click(position={"x": 1300, "y": 950})
    first.page.keyboard.press("1")  # first labels img0 open
    helpers.wait_until(
        lambda: json.loads((project.root / "labels.json").read_text())["images"][0]["label"] == "positive",
        what="the first tab's label",
    )
    second.see("labelled by tab #")  # the second tab sees whose label it is
    second.page.keyboard.press("2")  # and overwrites it: both are told
    second.notification("You changed another tab's label")
    first.notification("Another tab changed your label")
    helpers.wait_until(
        lambda: json.loads((project.root / "labels.json").read_text())["images"][0]["label"] == "negative",
        what="the overwrite on disk",
    )
    first.page.keyboard.press("U")  # the first tab puts its label back
    helpers.wait_until(
        lambda: json.loads((project.root / "labels.json").read_text())["images"][0]["label"] == "positive",
        what="the first tab's label back",
    )
    second.shot("overwritten")


def test_a_push_made_on_another_text_than_the_box_holds_never_lands(
    make_project, start_server, open_studio, helpers
):
    """The page's side of a push (studio.app.viser_page): the server's value "TEXT<mark>TAG" is shown only by a box
    whose text has that tag — one typed in since keeps its own text, so a push that crossed a keystroke on its way
    cannot wipe it — and either way the box tells the server what it now holds."""
    from studio.app.text_merge import marked

    project = make_project(images=0, template=None)
    project.vqa_templates[:] = START
    project.save()
    ui = open_studio(start_server(project.root))
    ui.tab("Prompts")
    ui.page.get_by_role("tab", name="VQA", exact=True).click()
    box = ui.textbox("VQA templates")
    box.wait_for()
    held = "\n".join(START)
    assert box.input_value() == held
    set_value = "(el, v) => { el.value = v; }"  # as React sets a value the server sent
    box.evaluate(set_value, marked("a push made on another text", "Is the door?"))
    assert box.input_value() == held  # kept: made on a text this box does not hold
    assert ui.page.evaluate("window.__studioPushesKept") == 1
    wanted = [START[0], "Is the hatch [open, closed]?"]
    box.evaluate(set_value, marked("\n".join(wanted), held))
    assert box.input_value() == "\n".join(wanted)  # shown: made on the text the box holds
    # the box told the server what it holds, in order: its own text (no change), then the new one, merged and saved
    helpers.wait_until(lambda: templates_on_disk(project.root) == wanted, what="the shown text on disk")
    assert ui.page.evaluate("window.__studioPushes") == 2
