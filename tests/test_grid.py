"""The grid without a browser: which images it shows, in which order, and what a tile says."""

from __future__ import annotations

import numpy as np
import pytest

from studio.app import grid as g
from studio.project import ImageEntry

IMAGES = [
    ImageEntry("a.png", 1, "opt"),
    ImageEntry("b.png", -1, "eval"),
    ImageEntry("c.png", None, "opt"),
    ImageEntry("d.png", 1, "eval"),
]
RUN = g.Verdicts(p={"a.png": 0.9, "b.png": 0.55, "d.png": 0.2}, verdict={"a.png": 1, "b.png": 0, "d.png": -1})
NAMES = {1: "open", -1: "closed", None: "unlabelled"}


def files(entries) -> list[str]:
    return [e.file for e in entries]


def test_filters_by_label_split_and_the_last_run():
    assert files(g.arrange(IMAGES, "upload order", "unlabelled", RUN)) == ["c.png"]
    assert files(g.arrange(IMAGES, "upload order", "eval", RUN)) == ["b.png", "d.png"]
    assert files(g.arrange(IMAGES, "upload order", "wrong", RUN)) == ["d.png"]  # open, said closed
    assert files(g.arrange(IMAGES, "upload order", "unsure", RUN)) == ["b.png"]
    assert files(g.arrange(IMAGES, "upload order", "wrong", g.Verdicts())) == []  # no run: nothing is wrong
    with pytest.raises(ValueError, match="unknown filter"):
        g.arrange(IMAGES, "upload order", "blue", RUN)


def test_sorts_by_p_margin_label_and_wrong_first():
    assert files(g.arrange(IMAGES, "p, low first", "all", RUN)) == ["d.png", "b.png", "a.png", "c.png"]
    assert files(g.arrange(IMAGES, "p, high first", "all", RUN)) == ["a.png", "b.png", "d.png", "c.png"]
    assert files(g.arrange(IMAGES, "least sure first (p near 0.5)", "all", RUN))[0] == "b.png"
    assert files(g.arrange(IMAGES, "label", "all", RUN)) == ["a.png", "d.png", "b.png", "c.png"]
    assert files(g.arrange(IMAGES, "wrong first", "all", RUN))[:2] == ["d.png", "b.png"]


def test_a_tile_says_its_label_split_p_and_verdict_and_is_clickable():
    assert g.caption(IMAGES[3], NAMES, RUN) == "open · D_eval · p 0.20 · ✗ wrong"
    assert g.caption(IMAGES[1], NAMES, RUN) == "closed · D_eval · p 0.55 · unsure"
    assert g.caption(IMAGES[2], NAMES, RUN) == "unlabelled · D_opt"
    odd = ImageEntry('x"<y>.png', -1, "eval")
    html = g.tile(odd, g.data_uri(np.zeros((4, 4, 3), np.uint8)), "t", size=96, selected=True)
    assert 'data-studio-tile="x&quot;&lt;y&gt;.png"' in html  # the name cannot break out of the attribute
    assert "dashed" in html and g.SELECTED_CSS in html and 'data-selected="true"' in html
