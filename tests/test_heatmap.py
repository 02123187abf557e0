"""The Scores tab's heatmap: one row per image (grouped by label), one column per prompt, from the cache."""

from __future__ import annotations

import numpy as np

from studio.app.heatmap import CELL, heatmap, render
from studio.imageio import encode_png
from studio.project import create_project
from tests import fixtures_models

tiny_itr = fixtures_models.tiny_itr


def test_rows_are_grouped_by_label_and_columns_are_the_prompts(tmp_path, tiny_itr):
    project = create_project(tmp_path / "p", positive="open", negative="closed", template="room")
    for i, label in enumerate([None, -1, 1, -1]):
        img = np.random.default_rng(i).integers(0, 256, (16, 20, 3), dtype=np.uint8)
        project.add_image(encode_png(img), f"h{i}.png", label, "opt")
    h = heatmap(project, tiny_itr, cache=tmp_path / "cache")
    n_q = len(project.prompts("itr"))
    assert h.rows == ["h2.png", "h1.png", "h3.png", "h0.png"]  # positive, negative, unlabelled
    assert h.matrix.shape == (4, n_q) and h.rgb.shape[2] == 3
    assert f"× {n_q} prompts" in h.caption and "1 open, 2 closed, 1 unlabelled" in h.caption


def test_render_scales_colours_and_greys_out_invalid_cells():
    m = np.array([[0.0, 1.0], [0.5, 0.2]])
    valid = np.array([[True, True], [True, False]])
    img = render(m, valid, [1, 1, 0])
    assert img.shape == (2 * CELL, 2 * CELL, 3)
    assert (img[-1, -1] == 160).all()  # the invalid cell
    assert img[0, CELL].sum() > img[CELL - 2, 0].sum()  # 1.0 brighter than 0.0 (viridis)


def test_all_recognizers_of_the_shipped_robot_projects_in_one_step(tmp_path, tiny_itr):
    from studio.app.shipped import ROBOT_PROJECTS, export_shipped_all
    from studio.runtime import Recognizer

    paths = export_shipped_all("tiny:itr", tmp_path / "exports", scorer=tiny_itr)
    assert [p.name for p in paths] == [f"{n}-tiny-itr-all.json" for n in ROBOT_PROJECTS]
    for path in paths:
        r = Recognizer.load(path, scorer=tiny_itr)
        assert r.doc["model_card"]["setting"] == "all" and r.kind == "itr"


def test_the_figure_has_axes_a_colour_bar_and_a_hover_naming_image_and_prompt(tmp_path, tiny_itr):
    from studio.app.heatmap import figure

    project = create_project(tmp_path / "p", positive="open", negative="closed", template="room")
    for i, label in enumerate([1, -1]):
        img = np.random.default_rng(i).integers(0, 256, (16, 20, 3), dtype=np.uint8)
        project.add_image(encode_png(img), f"h{i}.png", label, "opt")
    h = heatmap(project, tiny_itr, cache=tmp_path / "cache")
    fig = figure(h)
    trace = fig.data[0]
    assert list(trace.y) == ["h0.png", "h1.png"] and len(trace.x) == len(project.prompts("itr"))
    assert trace.colorbar.title.text and fig.layout.xaxis.title.text.startswith("prompt")
    assert fig.layout.yaxis.title.text == "image"
    assert "image %{y}" in trace.hovertemplate and "prompt %{x}: %{customdata[0]}" in trace.hovertemplate
    assert (
        trace.customdata[1][0][0] == project.prompts("itr")[0].text and trace.customdata[1][0][1] == "closed"
    )
