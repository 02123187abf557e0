"""The studio for a continuous project (project.json `"form": "continuous"`): clips of a change, not images.

`studio serve DIR` on such a project builds these tabs instead of the discrete ones (studio.app.server.build_app
hands over here): Clips (the list, adding one, the current clip's curve over its frames), Tuning (score the
clips, run the GA with live weight bars and the mean fit error), Results (OPT / ONE / ALL, the held-out clips'
curves) and Export (the continuous recognizer JSON). The server's StudioApp, its lock, notifications, jobs and
per-tab message log are the same; the project lives in `app.clips` (studio.app.clips_work.ClipsState), and
`app.state.project` stays None, so no discrete panel ever sees it.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import viser

from studio.app import clips_work as cw
from studio.app.layout import RoomLayout
from studio.app.safe import code, esc
from studio.app.server import Panel, StudioApp

#: (tab label, module under studio.app, class), as server.TABS for the discrete form
TABS: list[tuple[str, str, str]] = [
    ("Clips", "clips_panel", "ClipsPanel"),
    ("Tuning", "continuous_tuning", "ClipsTuningPanel"),
    ("Results", "continuous_results", "ClipsResultsPanel"),
    ("Export", "continuous_results", "ClipsExportPanel"),
]
#: the `what` of app.changed: the clip list or a clip's fields, the scores, a saved run
CLIPS, SCORES, RUN = "clips", "scores", "run"
RANDOM_NOTE = "⚠ random weights (a tiny test model): these figures mean nothing."


class ClipsPanelBase(Panel):
    """A tab of the continuous studio: the project and its computed state are `self.cs`."""

    @property
    def cs(self) -> cw.ClipsState:
        return self.app.clips


def header_text(cs: cw.ClipsState) -> str:
    p = cs.project
    n_opt = sum(c.split == "opt" for c in p.clips)
    return (
        f"**{esc(p.name)}** — continuous: {esc(p.start_state)} → {esc(p.end_state)} · {len(p.clips)} clips "
        f"({n_opt} opt, {len(p.clips) - n_opt} eval) · model {code(cs.model)} · {p.n_frames} frames per clip\n\n"
        f"<small>opened {esc(str(p.root))}</small>"
    )


def build_continuous(
    server: viser.ViserServer, project: str | Path, *, data_roots: Iterable[str | Path] = ()
) -> StudioApp:
    """The continuous studio on `server` (guards installed by the caller, as for the discrete one)."""
    app = StudioApp(server)
    app.state.data_roots = [Path(r) for r in data_roots]
    app.clips = cw.open_clips(project, app.state.data_roots)
    header = server.gui.add_markdown(header_text(app.clips))
    app.layout = RoomLayout(server, room=False, order=header.order + 0.5)  # no 3D room: the panel is wide

    def changed(what: str, _base: Any = app.changed) -> None:
        header.content = header_text(app.clips)
        for panel in app.panels:
            panel.changed(what)

    app.changed = changed  # type: ignore[method-assign]
    tabs = server.gui.add_tab_group()
    for label, module, cls in TABS:
        panel = getattr(importlib.import_module(f"studio.app.{module}"), cls)(app)
        panel.tab = tabs.add_tab(label)
        with panel.tab:
            panel.build()
        app.panels.append(panel)
    for panel in app.panels:
        panel.refresh()
    server.on_client_connect(app.connect)
    server.on_client_disconnect(lambda client: app.disconnect(client.client_id))
    return app
