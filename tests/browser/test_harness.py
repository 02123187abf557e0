"""The harness's own promise: a screenshot is an artifact, so a page too busy to be photographed warns and the test
goes on (the landing CI of eb42cd5 failed on one, after every check before it had passed)."""

from __future__ import annotations

import pytest

from tests.browser import conftest

pytestmark = pytest.mark.browser


def test_a_screenshot_of_a_blocked_page_warns_and_returns_none(browser, tmp_path, monkeypatch):
    monkeypatch.setattr(conftest, "SHOT_TIMEOUT_MS", 1_000)
    context = browser.new_context(viewport={"width": 320, "height": 200})
    try:
        page = context.new_page()
        page.set_content("<p>State Studio</p>")
        assert conftest.screenshot(page, tmp_path / "ok.png") == tmp_path / "ok.png"
        assert (tmp_path / "ok.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

        # The page's main thread busy for 4 s, as a renderer starved on a loaded machine: playwright's wait for the
        # page's fonts cannot run, so the screenshot times out.
        page.evaluate(
            "() => { setTimeout(() => { const end = Date.now() + 4000; while (Date.now() < end); }, 0); }"
        )
        with pytest.warns(UserWarning, match="screenshot busy.png not taken: .*Timeout"):
            assert conftest.screenshot(page, tmp_path / "busy.png") is None
        assert not (tmp_path / "busy.png").exists()
    finally:
        context.close()
