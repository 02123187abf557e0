"""GUI pieces the model-work tabs share: the model they work with, and a job's progress bar and status line.

The model dropdown appears in the Scores and the Tuning tab and is one choice (AppState.work_model): changing it in
either tab, or in another browser tab, moves both, and Results and Export follow it.
"""

from __future__ import annotations

from typing import Any

import viser

from studio.app import actions, jobs
from studio.app.model_panel import RANDOM_NOTE, is_tiny, model_specs
from studio.app.safe import code, esc

WORK_MODEL = "work_model"  # the `what` of app.changed when the chosen model moves


class ModelChoice:
    """A dropdown bound to AppState.work_model."""

    def __init__(self, panel: Any, label: str = "Model") -> None:
        self.panel = panel
        self.app = panel.app
        self.dropdown = panel.gui.add_dropdown(label, model_specs(), initial_value=model_specs()[0])
        self.note = panel.gui.add_markdown("")
        self.dropdown.on_update(self._chosen)

    def show(self) -> None:
        p = self.app.state.project
        if p is None:
            return
        spec = actions.work_model(self.app.state)
        specs = model_specs(p.model)
        if spec not in specs:
            specs.insert(0, spec)
        self.dropdown.options = specs
        if self.dropdown.value != spec:
            self.dropdown.value = spec
        default = "the project's model" if spec == p.model else f"the project's model is {code(p.model)}"
        self.note.content = (
            f"<small>{default}" + (f" · ⚠ {RANDOM_NOTE}" if is_tiny(spec) else "") + "</small>"
        )

    def _chosen(self, event: viser.GuiEvent) -> None:
        if event.client is None or self.app.state.project is None:
            return  # our own update of the value, not a person's choice
        spec = self.dropdown.value
        if spec == actions.work_model(self.app.state):
            return
        self.app.edit(event.client, WORK_MODEL, actions.choose_work_model, self.app.state, spec)


class JobView:
    """A progress bar and a status line for the jobs of one slot."""

    def __init__(self, gui: Any, unit: str = "steps") -> None:
        self.unit = unit
        self.bar = gui.add_progress_bar(0.0, animated=False)
        self.status = gui.add_markdown("")

    def show(self, status: jobs.JobStatus, extra: str = "") -> None:
        self.bar.value = round(100.0 * status.fraction, 1)
        self.bar.animated = status.running
        self.bar.color = {"failed": "red", "stopped": "yellow", "done": "green"}.get(status.state, "blue")
        line = jobs.describe(status, self.unit)
        self.status.content = "\n\n".join(x for x in (esc(line), extra) if x)  # line: names and errors


def not_ready(project, kind: str | None, *, labelled: bool = False) -> str | None:
    """Why model work cannot start on this project yet (None: it can): no images, no prompts of the model's kind,
    or — for tuning — no labelled image of a state in D_opt. The button is disabled and this is said beside it."""
    if project is None:
        return "no project is open"
    if not project.images:
        return "no images yet: add some in the Images tab"
    if kind in ("itr", "vqa") and not project.templates(kind) and not project.extras(kind):
        return f"no {kind.upper()} prompts yet: write templates in the Prompts tab"
    if labelled:
        opt = [e for e in project.images if e.split == "opt"]
        for label, name in ((1, project.positive), (-1, project.negative)):
            if not any(e.label == label for e in opt):
                return f"no {name} image is labelled in D_opt yet: label some in the Label tab"
    return None
