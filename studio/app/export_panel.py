"""The Export tab: the recognizer JSON a robot loads (studio.runtime), from the latest run of the chosen model, in
the setting chosen here — downloaded by the browser and kept under <project>/exports/ (written atomically).

It is `studio export`'s path (studio.recognizer.export_project), so the file is the one the CLI would write, and it
predicts what the Results table reports: the same weights, through the same decision rule.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import viser

from studio.app import actions, jobs
from studio.app.model_work import EXPORTS_DIR, Export, export, latest, refuse_download, snapshot
from studio.app.safe import code, esc
from studio.app.server import Panel
from studio.app.tuning_panel import RUN
from studio.app.work_ui import WORK_MODEL, JobView
from studio.tuning.ga import ONE_MEANS

SLOT = "export"
CHOICES = {
    "OPT (the GA's weights)": "opt",
    f"ONE ({ONE_MEANS})": "one",
    "ALL (equal weights)": "all",
}


class ExportPanel(Panel):
    def build(self) -> None:
        gui = self.gui
        gui.add_markdown(
            "A recognizer is one JSON file: the model, the prompts and their weights, the decision rule. A robot "
            "loads it with `studio.runtime` (no studio, no viser needed). The paper's robot used ALL."
        )
        self.run_md = gui.add_markdown("")
        self.setting = gui.add_dropdown("Setting", tuple(CHOICES), initial_value=next(iter(CHOICES)))
        self.onnx = gui.add_checkbox(
            "Also ONNX",
            initial_value=False,
            hint="the ITR image tower as an .onnx file beside the JSON: the robot then predicts with onnxruntime, "
            "no torch (studio export --onnx)",
        )
        self.export_btn = gui.add_button("Export and download", icon=viser.Icon.DOWNLOAD, color="green")
        self.view = JobView(gui, unit="steps")
        self.summary = gui.add_markdown("")
        self.files = gui.add_markdown("")
        self.export_btn.on_click(self._start)
        self.shipped_btn = gui.add_button(
            "Make ALL recognizers of the robot's refrigerator, cabinet and room door"
        )
        self.shipped_btn.on_click(self._shipped)
        self.setting.on_update(lambda _: self._show_run())  # ALL can be exported without a run

    def _shipped(self, event) -> None:
        """The shipped projects' ALL recognizers of the chosen model, into this project's exports/ (the Robot tab
        lists them)."""
        from studio.app.shipped import export_shipped_all

        with self.app.lock:
            if self.app.state.project is None:
                return
            spec, dest = actions.work_model(self.app.state), self.app.state.project.root / "exports"
        paths = self.app.prepare(event.client, _shipped_here, export_shipped_all, spec, dest)
        if not paths:
            return
        self._robot_follows()
        self.app.notify(
            event.client,
            f"Made {len(paths)} ALL recognizers",
            ", ".join(p.name for p in paths) + f" in {dest} (the Robot tab lists them)",
            color="green",
        )

    def _robot_follows(self) -> None:
        """The Robot tab lists exports/ files: show it the new ones without a Rescan press."""
        rescan = getattr(self.app.robot, "rescan", None)
        if rescan is not None:
            try:
                rescan()
            except Exception as err:  # the Robot tab's trouble must not turn an export into a failure
                print(f"Robot tab rescan after an export failed: {type(err).__name__}: {err}")

    def refresh(self) -> None:
        self.summary.content = ""
        self._show_run()

    def changed(self, what: str) -> None:
        if what in (RUN, WORK_MODEL, "model"):
            self._show_run()

    def _show_run(self) -> None:
        p = self.app.state.project
        if p is None:
            return
        spec = actions.work_model(self.app.state)
        try:
            run = latest(p, spec)
        except ValueError as err:
            self.run_md.content = f"⚠ {esc(err)}"
            run = None
        else:
            if run is None:
                self.run_md.content = (
                    f"No tuning run of {code(spec)} yet: OPT and ONE need one (run the GA in the Tuning tab). "
                    "ALL needs none — equal weights over the templates, no images, as the paper's robot ran."
                )
            else:
                where = run.path.name if run.path is not None else ""
                self.run_md.content = (
                    f"Exports the latest run of {code(spec)}: {code(where)} ({esc(run.engine)}, {run.generations_run} "
                    f"generations{', stopped early' if run.stopped else ''})."
                )
        self.export_btn.disabled = run is None and CHOICES.get(self.setting.value) != "all"
        folder = p.root / EXPORTS_DIR
        found = sorted([*folder.glob("*.json"), *folder.glob("*.onnx")]) if folder.is_dir() else []
        self.files.content = (
            f"<small>Kept in {code(folder)}: " + ", ".join(code(f.name) for f in found) + "</small>"
            if found
            else ""
        )

    def _start(self, event: viser.GuiEvent) -> None:
        client = event.client
        setting = CHOICES.get(self.setting.value)
        with self.app.lock:
            state = self.app.state
            if state.project is None or setting is None:
                self.app.notify(client, "Not done", "no project is open", color="red")
                return
            project, spec = snapshot(state.project), actions.work_model(state)
            onnx = bool(self.onnx.value)
            try:
                state.jobs.start(
                    SLOT,
                    f"Exporting {setting.upper()} of {spec}" + (" with its ONNX image tower" if onnx else ""),
                    lambda job: export(job, project, spec, setting, onnx),
                    lambda job: self._show(job, client),
                )
            except jobs.JobBusy as err:
                self.app.notify(client, "Not started", str(err), color="yellow", seconds=6)

    def _show(self, job: jobs.Job, client: viser.ClientHandle | None) -> None:
        st = job.status
        self.view.show(st)
        self.export_btn.disabled = st.running
        if st.state == "failed":
            self.app.notify(client, "Export failed", st.error or "", color="red")
            self._show_run()
        elif st.state == "done" and isinstance(job.result, Export):
            out: Export = job.result
            text = "```\n" + out.summary.replace("```", "'''") + "\n```"  # the fence cannot close early
            self.summary.content = text
            if client is not None:
                client.send_file_download(out.file_name, out.text.encode("utf-8"), save_immediately=True)
                if out.onnx_path is not None:
                    client.send_file_download(
                        out.onnx_path.name, out.onnx_path.read_bytes(), save_immediately=True
                    )
            self._robot_follows()
            tower = (
                f"\nand its image tower {out.onnx_path.name} beside it (onnxruntime, no torch)"
                if out.onnx_path
                else ""
            )
            self.app.notify(
                client,
                f"Exported {out.file_name}",
                f"downloaded, and kept as {out.path}{tower}",
                color="green",
                seconds=6,
            )
            self._show_run()


def _shipped_here(make: Any, spec: str, dest: Path) -> Any:
    """`make(spec, dest)` when the model's weights are here: a button's callback never starts a silent download
    (ValueError: Score fetches them, with progress, where the hub is reachable)."""
    refuse_download(spec)
    return make(spec, dest)
