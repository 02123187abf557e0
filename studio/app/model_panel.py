"""The Model tab: which model the project uses, whether its weights are on this machine, and what to do if not.

The app must start whatever the model: a project made for ViT-H-14 opens on a laptop with no weights, says so
plainly, and lets the user pick any model that can run here (the tiny random-weight ones included, marked as such).
"""

from __future__ import annotations

from dataclasses import dataclass

from studio.app import actions
from studio.app.server import Panel

RANDOM_NOTE = "random weights — figures mean nothing"


@dataclass
class ModelInfo:
    spec: str
    kind: str | None  # "itr", "vqa", or None when unknown
    available: bool | None  # None: cannot tell (the models module is not here yet)
    where: str  # the weights found, or why not
    stands_for: str = ""


def _models_module():
    try:
        import studio.models as models

        models.known_specs  # noqa: B018 - the API this panel needs
        models.weights_status  # noqa: B018
    except (ImportError, AttributeError):
        return None
    return models


def model_info(spec: str) -> ModelInfo:
    """What this machine can say about a spec, looking on disk only."""
    models = _models_module()
    if models is None:
        return ModelInfo(spec, None, None, "unknown: the models module (studio.models) is not installed yet")
    try:
        kind = models.parse_spec(spec).kind
        ok, where = models.weights_status(spec)
    except ValueError as err:  # SpecError is a ValueError
        return ModelInfo(spec, None, False, str(err))
    return ModelInfo(spec, kind, ok, where)


def model_specs(current: str | None = None) -> list[str]:
    """The catalogue of known specs (paper counterparts and tiny models), plus the project's own."""
    models = _models_module()
    specs: list[str] = []
    if models is not None:
        try:
            specs = [k.spec for k in models.known_specs()]
        except Exception:  # a half-written models module must not keep the app from starting
            specs = []
    if current and current not in specs:
        specs.insert(0, current)
    return specs or ([current] if current else ["tiny:itr"])


def is_tiny(spec: str) -> bool:
    return spec.startswith("tiny:")


def describe(info: ModelInfo) -> str:
    kind = {"itr": "image-text retrieval (ITR)", "vqa": "visual question answering (VQA)"}.get(
        info.kind or "", "kind unknown"
    )
    if info.available is None:
        status = f"availability unknown — {info.where}"
    elif info.available:
        status = (
            "weights found: `" + info.where + "`" if not is_tiny(info.spec) else f"runs here ({RANDOM_NOTE})"
        )
    else:
        status = (
            "**no weights on this machine.** " + info.where + "\n\n"
            "What to do: put the weights where the studio looks (a folder in `$STUDIO_MODELS`, or the library's "
            "own hub cache) and reopen the project — or choose another model below whose weights are here. "
            f"The tiny models always run, but with {RANDOM_NOTE}."
        )
    note = f"\n\n⚠ {RANDOM_NOTE}" if is_tiny(info.spec) else ""
    return f"`{info.spec}` — {kind}\n\n{status}{note}"


class ModelPanel(Panel):
    def build(self) -> None:
        gui = self.gui
        self.status = gui.add_markdown("")
        self.choice = gui.add_dropdown("Model", ["tiny:itr"], initial_value="tiny:itr")
        self.choice_info = gui.add_markdown("")
        self.use_btn = gui.add_button("Use this model for the project")
        self.catalogue = gui.add_markdown("")
        self.choice.on_update(self._chosen)
        self.use_btn.on_click(self._use)

    def refresh(self) -> None:
        p = self.app.state.project
        if p is None:
            return
        info = model_info(p.model)
        self.app.state.model_problem = None if info.available is not False else info.where
        self.status.content = "**This project's model**\n\n" + describe(info)
        specs = model_specs(p.model)
        self.choice.options = specs
        self.choice.value = p.model
        self.choice_info.content = ""
        self.catalogue.content = self._catalogue(specs)
        self.app.update_header()

    def changed(self, what: str) -> None:
        if what == "model":
            self.refresh()

    def _catalogue(self, specs: list[str]) -> str:
        rows = ["| model | kind | here? |", "| --- | --- | --- |"]
        for spec in specs:
            info = model_info(spec)
            here = {True: "yes", False: "no", None: "unknown"}[info.available]
            if is_tiny(spec):
                here += f" ({RANDOM_NOTE})"
            rows.append(f"| `{spec}` | {info.kind or '?'} | {here} |")
        return "\n".join(rows)

    def _chosen(self, event) -> None:
        if event.client is None:
            return
        self.choice_info.content = describe(model_info(self.choice.value))

    def _use(self, event) -> None:
        spec = self.choice.value
        info = model_info(spec)
        if info.available is False:
            self.app.notify(
                event.client, "Model has no weights here", f"{spec}: {info.where}", color="yellow"
            )
        self.app.edit(event.client, "model", actions.set_model, self.app.state, spec)
