"""The first steps under the header (issue 31 §6): add images → label → score → tune → export, the next one
highlighted, gone once all are done. Real project, app state and run files; no browser."""

from __future__ import annotations

import dataclasses

import numpy as np

from studio.app import actions
from studio.app.first_steps import (
    NEEDS_IMAGES,
    NEXT_CSS,
    done_steps,
    first_steps,
    hidden_tabs,
    hidden_tabs_marker,
)
from studio.app.state import AppState
from studio.imageio import encode_png
from studio.project import create_project
from studio.tuning.runs import save_run
from tests.test_runs import make_run


def png(i: int) -> bytes:
    return encode_png(np.random.default_rng(i).integers(0, 256, (12, 16, 3), dtype=np.uint8))


def test_the_next_step_is_highlighted_and_the_line_goes_once_all_are_done(tmp_path):
    project = create_project(
        tmp_path / "p", positive="open", negative="closed", template="room", model="tiny:itr"
    )
    state = AppState()
    actions.open_project(state, project.root)
    assert done_steps(state) == [False] * 5
    assert hidden_tabs(state) == list(NEEDS_IMAGES) == ["Label", "Scores", "Tuning", "Results"]
    assert 'data-studio-hide-tabs="Label,Scores,Tuning,Results"' in hidden_tabs_marker(state)
    line = first_steps(state)
    assert NEXT_CSS in line and "→ 1. Add images" in line and "Images tab" in line
    project = state.project
    project.add_image(png(1), "a.png", 1, "opt")
    assert "✓ 1. Add images" in first_steps(state) and "→ 2. Label" in first_steps(state)
    assert hidden_tabs(state) == [] and hidden_tabs_marker(state) == ""  # one image: every tab is needed now
    project.add_image(png(2), "b.png", -1, "opt")
    assert "→ 3. Score" in first_steps(state)
    save_run(project, dataclasses.replace(make_run("tiny:itr"), path=None))  # a tuning run: scored and tuned
    assert done_steps(state) == [True, True, True, True, False] and "→ 5. Export" in first_steps(state)
    (project.root / "exports").mkdir()
    (project.root / "exports" / "p-tiny-itr-opt.json").write_text("{}")
    assert first_steps(state) == ""
