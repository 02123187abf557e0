"""The Project tab: open a project from projects/ or any folder, create one, rename the two states."""

from __future__ import annotations

from studio.app import actions
from studio.app.safe import code, esc
from studio.app.server import Panel
from studio.project import DEFAULT_MODEL, PAPER_BEST_MODEL, paper_templates, printable, repo_projects_dir

NO_TEMPLATE = "(none: write your own)"


def _project_names() -> list[str]:
    root = repo_projects_dir()
    if not root.is_dir():
        return []
    # a folder name that is not UTF-8 could not be sent to the browser (nor picked): open it by its path
    return sorted(
        p.name for p in root.iterdir() if printable(p.name) == p.name and (p / "project.json").is_file()
    )


def _model_choices(current: str) -> list[str]:
    from studio.app.model_panel import model_specs

    specs = model_specs(current)
    return specs if current in specs else [current, *specs]


class ProjectsPanel(Panel):
    def build(self) -> None:
        gui = self.gui
        self.where = gui.add_markdown("")
        with gui.add_folder("Open a project"):
            names = _project_names() or ["(no projects under projects/)"]
            self.pick = gui.add_dropdown("In projects/", names, initial_value=names[0])
            self.open_btn = gui.add_button("Open selected")
            self.path = gui.add_text("Or a folder", "", hint="any folder holding a project.json")
            self.open_path_btn = gui.add_button("Open folder")
        with gui.add_folder("New project", expand_by_default=False):
            self.new_name = gui.add_text("Name or folder", "", hint="a bare name goes under projects/")
            self.new_template = gui.add_dropdown(
                "Templates", [NO_TEMPLATE, *paper_templates()], initial_value=NO_TEMPLATE
            )
            self.new_pos = gui.add_text("Positive state", "open")
            self.new_neg = gui.add_text("Negative state", "closed")
            self.new_model = gui.add_dropdown(
                "Default model", _model_choices(DEFAULT_MODEL), initial_value=DEFAULT_MODEL
            )
            gui.add_markdown(
                f"Small and quick on a CPU by default; the paper's best is `{PAPER_BEST_MODEL}` (3.9 GB, for a GPU)."
            )
            self.create_btn = gui.add_button("Create and open")
        with gui.add_folder("States of this project", expand_by_default=False):
            self.pos = gui.add_text("Positive (+1)", "")
            self.neg = gui.add_text("Negative (−1)", "")
            self.rename_btn = gui.add_button("Rename states")

        self.open_btn.on_click(self._open_selected)
        self.open_path_btn.on_click(self._open_path)
        self.new_template.on_update(self._template_chosen)
        self.create_btn.on_click(self._create)
        self.rename_btn.on_click(self._rename)

    def refresh(self) -> None:
        p = self.app.state.project
        if p is None:
            self.where.content = "No project is open."
            return
        self.where.content = (
            f"**Open:** {code(p.root)}  \n{esc(self.app.state.origin)}  \n"
            "Every edit is saved as it is made (atomically); deleted images wait in `.trash/` until you empty it."
        )
        self.pos.value, self.neg.value = p.positive, p.negative
        names = _project_names()
        if names:
            self.pick.options = names

    def changed(self, what: str) -> None:
        if what == "states":
            self.refresh()

    # -- callbacks ----------------------------------------------------------------------------------------------
    def _opened(self, client) -> None:
        self.app.project_opened()
        p = self.app.state.project
        if p is not None and p.problems:
            self.app.notify(
                client,
                f"{len(p.problems)} image(s) left out of {p.name}",
                "\n".join(why for _, why in p.problems[:10]),
                color="yellow",
            )

    def _open_selected(self, event) -> None:
        name = self.pick.value
        if name.startswith("(") or name not in _project_names():  # only what the list offers
            return
        if (
            self.app.edit(
                event.client, None, actions.open_project, self.app.state, repo_projects_dir() / name
            )
            is not None
        ):
            self._opened(event.client)

    def _open_path(self, event) -> None:
        path = self.path.value
        if self.app.edit(event.client, None, actions.open_folder, self.app.state, path) is not None:
            self._opened(event.client)

    def _template_chosen(self, event) -> None:
        if event.client is None or self.new_template.value == NO_TEMPLATE:
            return
        states = self.app.prepare(event.client, actions.template_states, self.new_template.value)
        if states is None:
            return
        self.new_pos.value, self.new_neg.value = states
        if not self.new_name.value.strip():
            self.new_name.value = self.new_template.value

    def _create(self, event) -> None:
        template = None if self.new_template.value == NO_TEMPLATE else self.new_template.value
        project = self.app.edit(
            event.client,
            None,
            actions.new_project,
            self.app.state,
            self.new_name.value,
            positive=self.new_pos.value,
            negative=self.new_neg.value,
            template=template,
            model=self.new_model.value,
        )
        if project is not None:
            self._opened(event.client)
            self.app.notify(event.client, "Project created", str(project.root), color="green", seconds=4)

    def _rename(self, event) -> None:
        self.app.edit(
            event.client, "states", actions.rename_states, self.app.state, self.pos.value, self.neg.value
        )
