"""The viser server of the studio: one shared state, one lock, one tab per panel.

The project's GUI lives on `server.gui`, so every browser tab sees and edits the same project live; what is one
person's (the labelling cursor and its image, the grid's selection, undo/redo, a text box being typed in) is built
per browser tab on `client.gui`, nested in the shared tab (viser allows a client's element inside a server
container). Callbacks run in viser's thread pool, and each edit takes `StudioApp.lock` so there is one writer at a
time (the project's own flock keeps other processes — another server, the CLI — from interleaving their writes).

Panels are classes with `build()` (called inside their tab), `connect(client)` (a browser tab opened: its own
widgets, inside the panel's tab), `disconnect(client_id)`, `refresh()` (a project was opened) and `changed(what)`
(an edit elsewhere: "images", "labels", "prompts", "model", "states"). Adding a panel is one line in `TABS`.

Keys and the page's clicks (studio.app.viser_patches' page shim sends them through one hidden per-tab text box,
`CHANNEL_LABEL`) are run by one worker thread in the order they came (`in_order`), so a fast typist's keys and
clicks are applied as typed.
"""

from __future__ import annotations

import importlib
import queue
import signal
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import viser

from studio.app import actions, gui_guard, viser_patches
from studio.app.jobs import JobBusy
from studio.app.layout import ROBOT_TAB, RoomLayout
from studio.app.safe import code, esc
from studio.app.state import AppState
from studio.app.viser_page import CHANNEL_LABEL  # the hidden per-tab box the page shim writes into
from studio.app.viser_patches import SECRET_PARAM, guarded_server, split_host
from studio.imageio import ImageError
from studio.project import SPLITS, ProjectChangedError, ProjectError, printable
from studio.project.clips import is_continuous_project
from studio.prompts import TemplateError

T = TypeVar("T")

SUCCESS_SECONDS = 5.0
#: Notifications kept in each browser tab's Messages log (a notification shown for seconds is not lost).
MESSAGES_KEPT = 50

#: Errors that carry a message meant for the user: shown as a notification, never as a traceback.
USER_ERRORS = (ProjectError, TemplateError, ImageError, ValueError, OSError)

#: (tab label, module under studio.app, class). Part 2 (scoring, tuning, results, export) adds rows here.
TABS: list[tuple[str, str, str]] = [
    ("Project", "projects_panel", "ProjectsPanel"),
    ("Images", "images_panel", "ImagesPanel"),
    ("Label", "labelling_panel", "LabellingPanel"),
    ("Prompts", "prompts_panel", "PromptsPanel"),
    ("Model", "model_panel", "ModelPanel"),
    ("Scores", "scoring_panel", "ScoresPanel"),
    ("Tuning", "tuning_panel", "TuningPanel"),
    ("Results", "results_panel", "ResultsPanel"),
    ("Export", "export_panel", "ExportPanel"),
]


class Panel:
    """One tab of the studio. Subclasses build their GUI once and update the handles in place."""

    #: told of a change before the other panels: its widgets are what the person is watching after a key
    follows_first: bool = False

    def __init__(self, app: StudioApp) -> None:
        self.app = app
        self.gui = app.server.gui
        self.tab: Any = None  # the panel's tab (a server container): per-client widgets are nested in it

    def build(self) -> None:
        raise NotImplementedError

    def connect(self, client: viser.ClientHandle) -> None:
        """A browser tab connected: build its own widgets (called inside the panel's tab)."""

    def disconnect(self, client_id: int) -> None:
        """A browser tab went away: forget its widgets."""

    def tab_shown(self, client: viser.ClientHandle, names: list[str]) -> None:
        """That browser tab shows the tab(s) `names` now (in order with its keys and clicks)."""

    def refresh(self) -> None:
        """A project was opened (or replaced): show it."""

    def changed(self, what: str) -> None:
        """Something changed elsewhere in the app; `what` is one of images, labels, prompts, model, states."""


@dataclass
class MessageLog:
    """One browser tab's last MESSAGES_KEPT notifications, newest first, in a folder below the tabs."""

    folder: viser.GuiFolderHandle
    text: viser.GuiMarkdownHandle
    items: deque = field(default_factory=lambda: deque(maxlen=MESSAGES_KEPT))
    #: notifications come from viser's pool threads at once: one writer at a time, or the join sees a deque mutated
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, title: str, body: str, color: str | None) -> None:
        with self.lock:
            self.items.appendleft((time.strftime("%H:%M:%S"), title, body, color))
            self.folder.label = f"Messages ({len(self.items)})"
            mark = {"red": "⚠ ", "yellow": "⚠ ", "green": "✓ "}.get(color or "", "")
            self.text.content = "\n\n".join(
                f"<small>{stamp}</small> {mark}**{esc(t)}**"
                + "".join(f"  \n{esc(line)}" for line in b.splitlines())
                for stamp, t, b, color in self.items
            )


class StudioApp:
    def __init__(self, server: viser.ViserServer, state: AppState | None = None) -> None:
        self.server = server
        self.state = state or AppState()
        self.lock = threading.RLock()
        self.panels: list[Panel] = []
        #: each browser tab's shown tab(s), as its page last said ("tab|NAMES")
        self.shown_tabs: dict[int, list[str]] = {}
        self.header: viser.GuiMarkdownHandle | None = None
        self.steps: viser.GuiMarkdownHandle | None = (
            None  # the first steps, until they are done (first_steps)
        )
        #: which tabs the page hides until they are needed (first_steps.hidden_tabs), as a marker its shim reads
        self.hide_tabs: viser.GuiHtmlHandle | None = None
        self.robot: Any = None  # the Robot tab (studio.app.robot_tab.RobotTab), when mounted
        self.clips: Any = None  # a continuous project (studio.app.clips_work.ClipsState), when open
        self.layout: RoomLayout | None = None  # the panel's width: the 3D room only when it is asked for
        self._ordered: queue.Queue = queue.Queue()
        self._channel_handlers: dict[str, tuple[Callable[[viser.ClientHandle, str], None], bool]] = {}
        self._value_listeners: dict[str, Callable[[Any], None]] = {}
        self.logs: dict[int, MessageLog] = {}
        threading.Thread(target=self._ordered_worker, name="studio-in-order", daemon=True).start()

    # -- keys and clicks, in the order they came -----------------------------------------------------------------
    def in_order(self, call: Callable[[Any], None], client: viser.ClientHandle | None) -> None:
        """Run `call(client)` on the one worker thread, after every key or click that came before it."""
        self._ordered.put((call, client))

    def _ordered_worker(self) -> None:
        while True:
            call, client = self._ordered.get()
            try:
                call(client)
            except Exception:  # a bug must not stop the keys after it
                traceback.print_exc()

    def hear_values(self, handle: Any, listener: Callable[[Any], None] | None) -> None:
        """Call `listener(value)` with every value a browser sends for input `handle`, in the order it sent them
        and at once, on viser's event loop — also one equal to the input's value, for which viser runs no
        callback (a prompt box confirming the text the server pushed: studio.app.prompts_panel). None: no more."""
        if listener is None:
            self._value_listeners.pop(handle._impl.uuid, None)
        else:
            self._value_listeners[handle._impl.uuid] = listener

    def _let_through(self, handle: Any, updates: Any) -> bool:
        if not gui_guard.check(handle, updates):
            return False
        listener = self._value_listeners.get(handle._impl.uuid)
        if listener is not None and "value" in updates:
            listener(updates["value"])
        return True

    def on_channel(
        self, kind: str, handler: Callable[[viser.ClientHandle, str], None], *, at_once: bool = False
    ) -> None:
        """Call `handler(client, payload)` for each "KIND|payload" the page sends: in order with keys and clicks
        (`in_order`), or `at_once` on viser's event loop (quick bookkeeping that must precede the messages after it,
        such as a batch of uploads announced before its files)."""
        self._channel_handlers[kind] = (handler, at_once)

    def _channel(self, client: viser.ClientHandle, value: str) -> None:
        _seq, _, rest = value.partition("|")
        kind, _, payload = rest.partition("|")
        found = self._channel_handlers.get(kind)
        if found is None:
            return
        handler, at_once = found
        if at_once:
            try:
                handler(client, payload)
            except Exception:
                traceback.print_exc()
        else:
            self.in_order(lambda c: handler(c, payload), client)

    def connect(self, client: viser.ClientHandle) -> None:
        """A browser tab connected: its channel, then each panel's own widgets inside the panel's tab. Its inputs
        (on client.gui, which viser dispatches apart from server.gui's) are behind the same guard, installed before
        the first of them exists."""
        viser_patches.guard_gui_updates(client.gui, self._let_through)
        channel = client.gui.add_text(CHANNEL_LABEL, "", order=-1e9)

        async def heard(event) -> None:  # on viser's event loop, in message order
            if event.client is not None and channel.value:
                self._channel(event.client, channel.value)

        channel.on_update(heard)
        if self.layout is not None:
            self.layout.connect(client)
        folder = client.gui.add_folder("Messages (0)", expand_by_default=False, order=1e9)
        with folder:
            text = client.gui.add_markdown("<small>The notifications of this tab, newest first.</small>")
        self.logs[client.client_id] = MessageLog(folder, text)
        with self.lock:
            for panel in self.panels:
                if panel.tab is None:
                    continue
                with panel.tab:
                    try:
                        panel.connect(client)
                    except Exception:  # one panel's bug must not leave the tab without the others
                        traceback.print_exc()

    def disconnect(self, client_id: int) -> None:
        if self.layout is not None:
            self.layout.disconnect(client_id)
        self.logs.pop(client_id, None)
        self.shown_tabs.pop(client_id, None)
        with self.lock:
            for panel in self.panels:
                panel.disconnect(client_id)
            self.state.label_views.pop(client_id, None)

    # -- running edits ------------------------------------------------------------------------------------------
    def edit(
        self, client: viser.ClientHandle | None, what: str | None, fn: Callable[..., T], *args: Any, **kw: Any
    ) -> T | None:
        """Run one edit under the lock; a user error becomes a red notification to the tab that asked, and
        changes nothing. `what` names what changed, so the other panels can follow (None: nothing to tell)."""
        with self.lock:
            ok, result = self._attempt(client, fn, *args, **kw)
            if ok and what is not None:
                self.changed(what)
            if self.state.overwrites:
                self._tell_overwrites()
            return result

    def _tell_overwrites(self) -> None:
        """A label another tab set in the last minute was changed: said in both tabs, each able to undo it."""
        p = self.state.project
        clients = self.server.get_clients()
        for file, by, of, theirs, mine in self.state.overwrites:
            was, now = (p.state_name(theirs), p.state_name(mine)) if p is not None else (theirs, mine)
            if by in clients:
                self.notify(
                    clients[by],
                    "You changed another tab's label",
                    f"{file}: {was} (tab #{of}, in the last minute) → {now}.\nU undoes it here; that tab can undo it too.",
                    color="yellow",
                )
            if of in clients:
                self.notify(
                    clients[of],
                    "Another tab changed your label",
                    f"{file}: {was} → {now} (tab #{by}).\nU in this tab puts yours back.",
                    color="yellow",
                )
        self.state.overwrites.clear()

    def prepare(
        self, client: viser.ClientHandle | None, fn: Callable[..., T], *args: Any, **kw: Any
    ) -> T | None:
        """Run the slow, read-only half of an edit (decoding an upload, expanding templates) WITHOUT the lock, so
        other tabs' edits go on meanwhile; its result is committed by a later `edit`. Errors as in `edit`."""
        return self._attempt(client, fn, *args, **kw)[1]

    def _attempt(self, client: viser.ClientHandle | None, fn: Callable[..., T], *args: Any, **kw: Any):
        try:
            return True, fn(*args, **kw)
        except ProjectChangedError as err:
            # Show what is on disk now (the other program's change), not our unsaved edit.
            with self.lock:
                self.reload_project()
            self.notify(client, "Not saved: the project changed on disk", str(err), color="red")
        except USER_ERRORS as err:
            self.notify(client, "Not done", str(err), color="red")
        except Exception as err:  # a bug: say so in the browser too, rather than fail silently
            traceback.print_exc()
            self.notify(client, "Internal error", f"{type(err).__name__}: {err}", color="red")
        return False, None

    def start_job(
        self,
        client: viser.ClientHandle | None,
        slot: str,
        title: str,
        work: Callable[[Any], Any],
        on_change: Callable[[Any], None] | None = None,
        **kwargs: Any,
    ) -> bool:
        """Start `work` in a job slot (studio.app.jobs.Jobs.start). A slot that is busy, or one it excludes, is
        told to the tab that asked and nothing starts; True when the job started."""
        try:
            self.state.jobs.start(slot, title, work, on_change, **kwargs)
        except JobBusy as err:
            self.notify(client, "Not started", str(err), color="yellow", seconds=6)
            return False
        return True

    def notify(
        self,
        client: viser.ClientHandle | None,
        title: str,
        body: str,
        *,
        color: str | None = None,
        seconds: float | None = None,
    ) -> None:
        """A notification to one tab (the one that acted), or to every tab when `client` is None. A success (green)
        closes itself after SUCCESS_SECONDS unless told otherwise, so they never pile up over the view; every one is kept
        in the tab's Messages log."""
        if seconds is None and color == "green":
            seconds = SUCCESS_SECONDS
        targets = [client] if client is not None else list(self.server.get_clients().values())
        title, body = printable(title), printable(body)  # an error naming a file that is not UTF-8
        for c in targets:
            c.add_notification(title, body, color=color, auto_close_seconds=seconds, with_close_button=True)
            log = self.logs.get(c.client_id)
            if log is not None:
                log.add(title, body, color)

    def changed(self, what: str) -> None:
        self.update_header()
        for panel in sorted(self.panels, key=lambda p: not p.follows_first):
            panel.changed(what)

    def shows(self, client_id: int, tab: str) -> bool:
        """Whether that browser tab may be showing `tab` now (True until its page has said which tab it shows):
        a panel may leave a hidden tab's redraw until the tab is shown (Panel.tab_shown)."""
        names = self.shown_tabs.get(client_id)
        return names is None or tab in names

    def readable(self, path: str | Path, what: str = "file") -> Path:
        """A path typed in the app, when it lies where this server may read (safe.check_path); else ProjectError."""
        return actions.readable(self.state, path, what)

    def reload_project(self) -> None:
        project = self.state.project
        if project is None:
            return
        try:
            actions.open_project(self.state, project.root, "reloaded")
        except USER_ERRORS as err:
            self.notify(None, "Could not reload the project", str(err), color="red")
            return
        self.project_opened()

    def project_opened(self) -> None:
        with self.lock:
            self.update_header()
            for panel in self.panels:
                panel.refresh()

    # -- the header ---------------------------------------------------------------------------------------------
    def update_header(self) -> None:
        if self.header is None:
            return
        p = self.state.project
        if p is None:
            self.header.content = "**No project open.** Open or create one in the Project tab."
            return
        c = p.counts()
        keyed = p.states if p.more_states else ("positive", "negative")  # K states: counts keyed by name
        split = " · ".join(
            f"D_{s}: "
            + ", ".join(f"{c[s][k]} {n}" for k, n in zip(keyed, p.states, strict=True))
            + (f", {c[s]['unlabelled']} unlabelled" if c[s]["unlabelled"] else "")
            for s in SPLITS
        )
        lines = [
            f"**{esc(p.name)}** — {esc(' / '.join(p.states))} · {esc(split)}",
            f"<small>{esc(self.state.origin)}</small>",
        ]
        if self.state.model_problem:
            lines.append(f"<small>⚠ model {code(p.model)}: no weights here — see the Model tab</small>")
        self.header.content = "\n\n".join(lines)
        if self.steps is not None:
            from studio.app.first_steps import first_steps

            text = first_steps(self.state)
            self.steps.content = text
            self.steps.visible = bool(text)
        if self.hide_tabs is not None:
            from studio.app.first_steps import hidden_tabs_marker

            self.hide_tabs.content = hidden_tabs_marker(self.state)


def _mount_robot_tab(app: StudioApp, tab: Any) -> None:
    """The simulator's Robot tab, when its module exists; otherwise say where it will come from."""
    try:
        viser_view = importlib.import_module("studio.app.robot_tab")
        mount = viser_view.mount_robot_tab
    except (ImportError, AttributeError) as err:
        with tab:
            app.server.gui.add_markdown(
                "The simulated robot's view appears here once `studio.app.robot_tab` is installed "
                f"(not available: {esc(err)})."
            )
        return
    app.robot = mount(
        app.server, tab, project_getter=lambda: app.state.project, path_check=app.readable, lazy=True
    )
    # the patrol folders of servers killed before their exit handler ran
    getattr(viser_view, "sweep_dead_temp", lambda: None)()
    layout = app.layout
    if layout is not None:  # Patrol is pressed on the Robot tab: the room is beside it
        app.robot.patrol_button.on_click(lambda e: layout.tab_shown(e.client, ROBOT_TAB))


def _tab_shown(app: StudioApp, client: viser.ClientHandle, payload: str) -> None:
    """The page shim's "tab|NAMES": the room beside the Robot tab only, built the first time it is shown; the
    panels told (in order with the keys and clicks), so a tab whose redraw waited for it is drawn now."""
    names = payload.split(",")
    if client is not None:  # (None: a test or script, no page)
        app.shown_tabs[client.client_id] = names

        def tell(c: viser.ClientHandle) -> None:
            with app.lock:
                for panel in app.panels:
                    panel.tab_shown(c, names)

        app.in_order(tell, client)
    if app.layout is None:
        return
    if app.layout.tab_shown(client, names) and app.robot is not None and not app.robot.room_built:
        threading.Thread(target=app.robot.ensure_room, name="robot-room", daemon=True).start()


def build_app(
    server: viser.ViserServer,
    project: str | Path | None = None,
    *,
    robot: bool = True,
    data_roots: Iterable[str | Path] = (),
) -> StudioApp:
    """Put the studio's GUI on `server` and open `project` (or the scratch project when None).

    `robot=False` leaves the simulated room out of the 3D view: in a browser without a GPU its software
    rendering takes most of a small machine's CPU. `data_roots` are the folders (besides the open project, the
    projects folder and the studio's home) that a path typed in the app may point into. Every value a browser
    sends is checked against what the GUI offered before any handler runs (studio.app.gui_guard).
    """
    viser_patches.guard_gui_updates(server.gui, gui_guard.check)  # before any handler of ours exists
    viser_patches.drop_share_requests(server)  # the share button is hidden; its message is refused too
    server.gui.configure_theme(show_share_button=False, control_width="large", dark_mode=False)
    server.gui.set_panel_label("State Studio")
    if project is not None and is_continuous_project(project):  # clips, not images: its own tabs
        continuous = importlib.import_module("studio.app.continuous_app")  # it imports this module
        return continuous.build_continuous(server, project, data_roots=data_roots)
    app = StudioApp(server)
    app.state.data_roots = [Path(r) for r in data_roots]
    if project is None:
        actions.open_scratch(app.state)
    else:
        actions.open_project(app.state, project)
    app.header = server.gui.add_markdown("")
    app.steps = server.gui.add_markdown("", visible=False)
    app.hide_tabs = server.gui.add_html("")
    # the 3D room only when a browser tab asks for it (studio.app.layout): its control just under the header
    app.layout = RoomLayout(server, room=robot, order=app.header.order + 0.5)
    app.on_channel("tab", lambda client, payload: _tab_shown(app, client, payload), at_once=True)
    tabs = server.gui.add_tab_group()
    for label, module, cls in TABS:
        panel = getattr(importlib.import_module(f"studio.app.{module}"), cls)(app)
        panel.tab = tabs.add_tab(label)
        with panel.tab:
            panel.build()
        app.panels.append(panel)
    robot_tab = tabs.add_tab(ROBOT_TAB)
    if robot:
        _mount_robot_tab(app, robot_tab)
    else:
        with robot_tab:
            server.gui.add_markdown("The simulated robot is off (`studio serve --no-robot`).")
    app.project_opened()
    server.on_client_connect(app.connect)
    server.on_client_disconnect(lambda client: app.disconnect(client.client_id))
    return app


def serve(
    project_path: str | Path | None,
    host: str = "127.0.0.1",
    port: int = 8080,
    *,
    robot: bool = True,
    ready: Callable[[str], None] | None = None,
    secret: str | None = None,
    allow_hosts: Iterable[str] = (),
    data_roots: Iterable[str | Path] = (),
) -> None:
    """Start the studio and block until interrupted. `ready(url)` is called once the server listens.

    Only pages of the studio's own origin, under an allowed Host name, may connect (studio.app.viser_patches);
    beyond 127.0.0.1 `secret` is required (GuardError otherwise) and `url` carries it.
    """
    allow_hosts = list(allow_hosts)
    # a terminate runs the exit handlers (the patrol's temp folder)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    server, _guard = guarded_server(
        host, port, secret=secret, allow_hosts=allow_hosts, label="State Studio", verbose=False
    )
    try:
        build_app(server, project_path, robot=robot, data_roots=data_roots)
        if ready is not None:
            ready(server_url(host, server.get_port(), secret, allow_hosts))
        while True:
            time.sleep(3600)
    finally:
        server.stop()


def server_url(host: str, port: int, secret: str | None, allow_hosts: list[str]) -> str:
    """The URL to open: under the first allowed name when binding every address, with the secret when there is one."""
    shown = host
    if host in ("0.0.0.0", "::", ""):
        shown = split_host(allow_hosts[0])[0] if allow_hosts else "127.0.0.1"
    if ":" in shown and not shown.startswith("["):
        shown = f"[{shown}]"
    return f"http://{shown}:{port}/" + (f"?{SECRET_PARAM}={secret}" if secret else "")
