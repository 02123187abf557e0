"""A continuous project in the browser: `studio serve` on it shows the Clips tab — the clip list, and once the clips
are scored the current clip's Plotly curve with its frames as thumbnails under the time axis."""

from __future__ import annotations

import numpy as np
import pytest

from studio.imageio import encode_png
from studio.project.clips import ClipEntry, create_clips_project

pytestmark = pytest.mark.browser
N_FRAMES = 6


def make_continuous(root):
    project = create_clips_project(root, start="closed", end="open", model="tiny:itr")
    project.settings.update({"n_frames": N_FRAMES, "n_rand": 1, "max_shift": 0.0})
    for c in range(2):
        folder = root / "clips" / f"door-{c}"
        folder.mkdir(parents=True)
        for i in range(8):  # a dark panel growing across a light one
            img = np.full((32, 40, 3), 200, dtype=np.uint8)
            img[:, : 5 * i] = (30 + 20 * c, 30, 40)
            (folder / f"frame_{i:03d}.png").write_bytes(encode_png(img))
        project.add_clip(ClipEntry(f"door-{c}", f"clips/door-{c}", "opt" if c == 0 else "eval", fps=4.0))
    project.save()
    return project


def test_a_continuous_project_shows_its_clips_and_the_curve_with_thumbnails(
    tmp_path, start_server, open_studio
):
    project = make_continuous(tmp_path / "door")
    ui = open_studio(start_server(project.root), ready="Clips")
    ui.tab("Clips")
    table = ui.visible(ui.page.locator(".studio-clips"))
    table.wait_for()
    assert table.get_attribute("data-clips") == "2"
    assert [r.get_attribute("data-clip") for r in table.locator("tr[data-clip]").all()] == [
        "door-0",
        "door-1",
    ]
    ui.see("Not scored yet")
    ui.tab("Tuning")
    ui.button("Score the clips").click()
    ui.see("Scoring the clips with tiny:itr: done", timeout=120_000)
    ui.tab("Clips")
    plot = ui.visible(ui.page.locator(".js-plotly-plot"))
    plot.wait_for(timeout=60_000)
    # the thumbnails: one layout image per sampled frame, under the plot's time axis
    images = plot.locator("g.layer-above image")
    ui.page.wait_for_function(
        "n => document.querySelectorAll('.js-plotly-plot g.layer-above image').length >= n", arg=N_FRAMES
    )
    assert images.count() == N_FRAMES
    axis = plot.locator(".xaxislayer-above").first.bounding_box()
    first = images.first.bounding_box()
    assert first["y"] >= axis["y"], "the thumbnails lie under the time axis"
    assert images.first.get_attribute("href", timeout=5_000).startswith("data:image/png;base64,")
    ui.see("frame 0 · t = 0.00 s")  # the frame shown large under the slider
    # hover the third point: its hover names its frame and time (the thumbnail under it is that frame)
    where = plot.evaluate(
        """gd => { const xa = gd._fullLayout.xaxis, ya = gd._fullLayout.yaxis, d = gd.data[0];
                   return [xa._offset + xa.l2p(d.x[2]), ya._offset + ya.l2p(d.y[2]), d.x[2]]; }"""
    )
    box = plot.bounding_box()
    hover = ui.visible(ui.page.locator(".hoverlayer .hovertext"))
    for attempt in range(6):  # plotly may still be laying the plot out
        ui.page.mouse.move(box["x"] + where[0] - 15, box["y"] + where[1] - 15)
        ui.page.mouse.move(box["x"] + where[0], box["y"] + where[1], steps=5)
        try:
            hover.wait_for(timeout=5_000)
            break
        except Exception:
            if attempt == 5:
                raise
    assert f"frame 2 · t = {where[2]:.2f} s" in hover.text_content()
    ui.shot("continuous-clips")
