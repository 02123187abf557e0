"""The grid in the browser: click opens a tile in the Label tab, shift-click selects a run, one bulk label sets all."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytestmark = pytest.mark.browser


def labels_on_disk(root: Path) -> dict[str, str | None]:
    return {e["file"]: e["label"] for e in json.loads((root / "labels.json").read_text())["images"]}


def test_click_and_shift_click_select_ten_tiles_and_one_bulk_label_sets_all_ten(
    make_project, start_server, open_studio, helpers
):
    project = make_project(images=14)
    for e in project.images:
        e.label = None
    project.save()
    server = start_server(project.root)
    ui = open_studio(server)
    ui.tab("Images")
    tile = lambda i: ui.visible(ui.page.locator(f'[data-studio-tile="img{i}.png"]'))  # noqa: E731
    tile(2).click()  # a plain click opens it in the Label tab
    ui.see("image 3 of 14")
    assert ui.page.get_by_role("tab", name="Label", exact=True).get_attribute("aria-selected") == "true"
    ui.tab("Images")
    tile(11).click(modifiers=["Shift"])  # from img2 to img11: ten tiles
    ui.see("10 selected")
    assert ui.page.locator('[data-studio-tile][data-selected="true"]').count() == 10
    ui.button("closed").click()  # "Label selected: closed"
    want = {f"img{i}.png": ("negative" if 2 <= i <= 11 else None) for i in range(14)}
    helpers.wait_until(lambda: labels_on_disk(project.root) == want, what="ten tiles labelled closed")
    ui.see("closed · D_opt")  # the tiles' captions follow
    tile(5).click(modifiers=["Control"])  # ctrl-click takes one out of the selection
    ui.see("9 selected")
    ui.page.keyboard.press("1")  # on the Images tab a label key labels the selection
    want.update({f"img{i}.png": "positive" for i in range(2, 12) if i != 5})
    helpers.wait_until(lambda: labels_on_disk(project.root) == want, what="nine tiles labelled open by key")
    ui.shot("grid")


def test_the_big_image_scales_with_the_window_and_a_neighbour_opens_on_click(
    make_project, start_server, open_studio
):
    server = start_server(make_project(images=6).root)
    ui = open_studio(server)
    ui.tab("Label")
    ui.see("image 1 of 6")
    widths = []
    for width in (1280, 1920):
        ui.page.set_viewport_size({"width": width, "height": 1400})
        ui.page.wait_for_function(
            f"() => document.querySelector('[role=tablist]').getBoundingClientRect().right > {width - 200}"
        )
        big = ui.visible(ui.page.locator("img[data-studio-big]"))
        widths.append(big.bounding_box()["width"])
    assert widths[1] > widths[0] > 900, widths  # the image grows with the window, not a fixed 440 px
    ui.visible(ui.page.locator('[data-studio-tile="img4.png"]')).click()  # a tile of the neighbour strip
    ui.see("image 5 of 6")


def test_a_grid_left_behind_by_label_keys_is_drawn_when_its_tab_shows(
    make_project, start_server, open_studio, helpers
):
    """Issue 31: a label key on the Label tab no longer redraws this browser tab's hidden grid (the tiles were most
    of a key's bytes); the grid is drawn when the Images tab is shown again, with the new labels."""
    project = make_project(images=4)  # img0 open, img1 closed, …
    server = start_server(project.root)
    ui = open_studio(server)
    ui.tab("Images")
    tile = lambda i: ui.visible(ui.page.locator(f'[data-studio-tile="img{i}.png"]'))  # noqa: E731
    assert "open" in tile(0).inner_text()
    ui.tab("Label")
    ui.see("image 1 of 4").click()  # the focus on the page (not on a button)
    ui.page.keyboard.press("2")  # img0 → closed
    ui.see("image 2 of 4")
    helpers.wait_until(
        lambda: labels_on_disk(project.root)["img0.png"] == "negative", what="the label on disk"
    )
    hidden = ui.page.locator('[data-studio-tile="img0.png"]').first
    assert "open" in hidden.inner_text(), (
        "the hidden grid was redrawn at the key (its bytes sent for nothing)"
    )
    ui.tab("Images")
    ui.page.wait_for_function(
        """() => [...document.querySelectorAll('[data-studio-tile="img0.png"]')]
                 .some((t) => t.offsetParent && t.innerText.includes('closed'))"""
    )
