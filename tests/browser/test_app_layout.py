"""The 3D room only where it is needed: the panel has the screen on every tab (labelling above all), and the room
gets its share when "Show the 3D room" is ticked or a patrol starts (studio.app.layout). Measured in chromium: the
width of the 3D canvas (react-three-fiber's `canvas[data-engine]`) and of the panel's tab list, in a 1400 px window.
"""

from __future__ import annotations

import pytest

from studio.app.layout import LABEL

pytestmark = pytest.mark.browser

WIDTHS_JS = """() => {
  const canvas = document.querySelector('canvas[data-engine]');
  const tabs = [...document.querySelectorAll('[role=tablist]')].find(t => t.getBoundingClientRect().width > 0);
  return {
    scene: canvas ? canvas.getBoundingClientRect().width : null,
    panel: tabs ? tabs.getBoundingClientRect().width : null,
  };
}"""


def widths(ui) -> dict:
    return ui.page.evaluate(WIDTHS_JS)


def test_without_the_robot_the_panel_has_the_screen_and_no_room_control(
    make_project, start_server, open_studio
):
    server = start_server(make_project(images=2).root)
    ui = open_studio(server)
    ui.tab("Label")
    ui.page.wait_for_function(f"() => ({WIDTHS_JS})().panel > 1000", timeout=30_000)
    w = widths(ui)
    assert w["scene"] is None or w["scene"] < 300, w  # a sliver at most
    assert ui.page.get_by_text(LABEL, exact=True).filter(visible=True).count() == 0
    ui.shot("wide")


def test_the_room_is_shown_when_asked_for_and_the_screen_goes_back_to_the_panel(
    make_project, start_server, open_studio
):
    server = start_server(make_project(images=2).root, robot=True)
    ui = open_studio(server)
    ui.page.wait_for_function(f"() => ({WIDTHS_JS})().scene !== null", timeout=120_000)
    ui.page.wait_for_function(f"() => ({WIDTHS_JS})().panel > 1000", timeout=30_000)
    assert widths(ui)["scene"] < 300  # the Images and Label tabs open with the room out of the way
    toggle = ui.page.get_by_text(LABEL, exact=True).filter(visible=True).first
    toggle.click()
    ui.page.wait_for_function(f"() => ({WIDTHS_JS})().scene > 700", timeout=30_000)
    assert widths(ui)["panel"] < 700
    ui.shot("room")
    toggle.click()
    ui.page.wait_for_function(f"() => ({WIDTHS_JS})().scene < 300", timeout=30_000)
    assert widths(ui)["panel"] > 1000
