"""The Label tab: one large current image, a dense strip of its neighbours, one key per action.

Each browser tab has its own view (`TabView`, built on `client.gui` when the tab connects): its own image under its
own cursor, its range, its undo and redo — two people labelling side by side never move each other's cursor, and
a key labels the image its own tab shows (studio.app.labelling_actions). The shared part (the active-labelling
curve, auto split) is on `server.gui`. Keys go through viser's command API (`gui.add_command(hotkey=...)`, also in
the command palette, Ctrl/Cmd+K); the page shim (studio.app.viser_patches) lets the label keys through only
while the Label tab is shown:

    1 / 2 / 0   label positive / negative / unlabelled, and go to the next image (K states: 1 … K)
    → / ←       next / previous image          N   next unlabelled image
    S           switch the split (D_opt ↔ D_eval)
    U, Ctrl/Cmd+Z   undo this tab's last edit (labels, a range, delete, restore, upload, auto split)
    Ctrl/Cmd+Shift+Z   redo
    M           mark one end of a range (the cursor is the other); the range buttons then label or split it all
    L           label next: go to the unlabelled image the latest re-tune's weights are least sure of

Keys arrive in order on viser's event loop and are handed to the app's one ordered worker (StudioApp.in_order),
so a fast typist's keys are applied in the order typed.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser

from studio.app import grid as g
from studio.app import labelling_actions as la
from studio.app import state_keys
from studio.app.actions import require, thumb_uri, whole_number
from studio.app.active_work import ActiveLoop
from studio.app.big_image import BigImages, big_image_html
from studio.app.safe import esc
from studio.app.server import USER_ERRORS, Panel
from studio.imageio import ImageError

TILE = 88  # px, a neighbour in the strip
STRIP = 12  # neighbours shown


def run_note(state, entry) -> str:
    """ " · last run: p 0.91, says open ✓" — the evaluated run's OPT recognizer on this image (labelled ones)."""
    r = state.results
    if r is None or entry.file not in r.verdict:
        return ""
    p, v = r.p.get(entry.file), r.verdict[entry.file]
    project = state.project
    unsure = v == r.unsure_mark
    said = "unsure" if unsure else f"says {project.state_name(v)}"
    mark = "" if unsure or entry.label is None else " ✓" if v == entry.label else " ✗"
    return " · last run: " + (f"p {p:.2f}, " if p is not None else "") + esc(said) + mark


def _theirs_note(state, entry, who) -> str:
    """ " · labelled by tab #3, 12 s ago" — another tab's recent label: changing it will be said to both."""
    theirs = la.recent_label(state, entry.file, who)
    if theirs is None:
        return ""
    return f" · ⚑ labelled by tab #{theirs[0]}, {theirs[1]:.0f} s ago"


@dataclass
class TabView:
    """One browser tab's Label widgets (on its `client.gui`): its image, its buttons, its range."""

    client: viser.ClientHandle
    where: viser.GuiMarkdownHandle
    big: viser.GuiHtmlHandle
    pos_btn: viser.GuiButtonHandle
    neg_btn: viser.GuiButtonHandle
    none_btn: viser.GuiButtonHandle
    nav: viser.GuiButtonGroupHandle
    next_btn: viser.GuiButtonHandle
    split_btn: viser.GuiButtonHandle
    undo_btn: viser.GuiButtonGroupHandle
    strip: viser.GuiHtmlHandle
    range_text: viser.GuiMarkdownHandle
    mark_btn: viser.GuiButtonHandle
    range_label: viser.GuiButtonGroupHandle
    range_split: viser.GuiButtonGroupHandle
    #: where the buttons of states 3 … K go (K > 2), and those made so far (made when a K-state project shows)
    more_order: float = 0.0
    more_btns: list = None  # type: ignore[assignment]


class LabellingPanel(Panel):
    follows_first = True  # after a label key the person watches the cursor move, not the grid of another tab

    def build(self) -> None:
        gui = self.gui
        self.views: dict[int, TabView] = {}
        self.big = BigImages()
        # Each browser tab's own widgets (connect) go between this line and the shared folders below.
        self.anchor = gui.add_markdown("")
        with gui.add_folder("Active labelling", expand_by_default=True):
            self.loop_text = gui.add_markdown(
                "<small>After each label a quick GA re-tunes in the background; the plot shows accuracy on the "
                "labelled D_eval images against the number of D_opt labels.</small>"
            )
            self.loop_plot = gui.add_uplot(
                (np.array([0.0, 1.0]), np.zeros(2)),
                (
                    viser.uplot.Series(label="D_opt labels"),
                    viser.uplot.Series(label="D_eval accuracy %", stroke="#c93c3c", width=2, scale="%"),
                ),
                title="Held-out accuracy vs labels",
                scales={
                    "x": viser.uplot.Scale(time=False, auto=True),
                    "%": viser.uplot.Scale(auto=False, range=(0.0, 100.0)),
                },
                axes=(
                    viser.uplot.Axis(label="D_opt labels"),
                    viser.uplot.Axis(scale="%", label="accuracy %"),
                ),
                aspect=2.4,
                visible=False,
            )
        with gui.add_folder("Auto split", expand_by_default=False):
            self.per_state = gui.add_number("N per state", 10, min=1, step=1)
            self.auto_btn = gui.add_button("Auto split: N per state to D_opt, the rest to D_eval")
        gui.add_markdown(
            "<small>Keys (on this tab): 1 / 2 / 0 (K states: 1 … K / 0) label and move on · ← → move · N next unlabelled · S switch "
            "split · U or Ctrl/Cmd+Z undo · Ctrl/Cmd+Shift+Z redo · M range start · L label next · ? all keys. "
            "Also in the command palette (Ctrl/Cmd+K).</small>"
        )
        self.auto_btn.on_click(self._auto)
        self.loop = ActiveLoop()
        #: the commands of keys 1 and 2, their palette labels naming the open project's states
        self._label_cmds: dict[str, Any] = {}
        self._retune_wanted = threading.Event()
        threading.Thread(target=self._retune_worker, name="studio-retune", daemon=True).start()
        for label, key, fn, args in (
            ("Label positive, next image", "1", la.label_key, ("1",)),
            ("Label negative, next image", "2", la.label_key, ("2",)),
            ("Mark unlabelled, next image", "0", la.label_current, (None,)),
            ("Next image", "arrowright", la.move, (1,)),
            ("Previous image", "arrowleft", la.move, (-1,)),
            ("Next unlabelled image", "N", la.next_unlabelled, ()),
            ("Switch split (D_opt / D_eval)", "S", la.switch_split, ()),
            ("Mark range start", "M", la.mark, ()),
        ):
            handle = self._command(label, key, fn, *args)
            if key in ("1", "2"):
                self._label_cmds[key] = handle
        #: keys 3 … K of the open project (K > 2), made when it opens, removed when a project of fewer opens
        self._state_cmds: dict[str, Any] = {}
        nxt = self.app.server.gui.add_command("Label next: the most informative image", hotkey="L")
        nxt.on_trigger(self._queued(lambda client: self._label_next(client)))
        for label, key, modifier, call in (
            ("Undo the last edit of this tab", "U", None, self._undo),
            ("Undo the last edit of this tab", "Z", "cmd/ctrl", self._undo),
            ("Redo what was undone", "Z", "cmd/ctrl+shift", self._redo),
        ):
            handle = self.app.server.gui.add_command(label, hotkey=key, modifier=modifier)
            handle.on_trigger(self._queued(call))

    def connect(self, client: viser.ClientHandle) -> None:
        """This browser tab's own image, buttons and range, just under the anchor line of the shared tab."""
        gui, base = client.gui, self.anchor.order
        order = iter(base + k / 100 for k in range(1, 99))
        view = TabView(
            client=client,
            where=gui.add_markdown("", order=next(order)),
            big=gui.add_html("", order=next(order)),
            pos_btn=gui.add_button("positive [1]", order=next(order)),
            neg_btn=gui.add_button("negative [2]", order=next(order)),
            more_order=next(order),
            more_btns=[],
            none_btn=gui.add_button("unlabelled [0]", order=next(order)),
            nav=gui.add_button_group("Go", ("◀ [←]", "next unlabelled [N]", "[→] ▶"), order=next(order)),
            next_btn=gui.add_button(
                "Label next: the image the weights are least sure of [L]", color="blue", order=next(order)
            ),
            split_btn=gui.add_button("Switch split [S]", order=next(order)),
            undo_btn=gui.add_button_group("Edits", ("Undo [U]", "Redo [Ctrl+Shift+Z]"), order=next(order)),
            strip=gui.add_html("", order=next(order)),
            range_text=gui.add_markdown("", order=next(order)),
            mark_btn=gui.add_button("Mark range start here [M]", order=next(order)),
            range_label=gui.add_button_group(
                "Label range", ("positive", "negative", "unlabelled"), order=next(order)
            ),
            range_split=gui.add_button_group("Range to", ("D_opt", "D_eval"), order=next(order)),
        )
        view.pos_btn.on_click(lambda e: self._run(e.client, la.label_key, "1"))
        view.neg_btn.on_click(lambda e: self._run(e.client, la.label_key, "2"))
        view.none_btn.on_click(lambda e: self._run(e.client, la.label_current, None))
        view.nav.on_click(self._nav)
        view.next_btn.on_click(lambda e: self._label_next(e.client))
        view.split_btn.on_click(lambda e: self._run(e.client, la.switch_split))
        view.undo_btn.on_click(
            lambda e: (self._undo if e.target.value.startswith("Undo") else self._redo)(e.client)
        )
        view.mark_btn.on_click(lambda e: self._run(e.client, la.mark, what=None))
        view.range_label.on_click(self._range_label)
        view.range_split.on_click(
            lambda e: self._run(e.client, la.split_selection, "opt" if e.target.value == "D_opt" else "eval")
        )
        with self.app.lock:
            self.views[client.client_id] = view
            self.show(client.client_id)

    def disconnect(self, client_id: int) -> None:
        self.views.pop(client_id, None)

    def _state_keys(self, p) -> None:
        """The label keys 3 … K of this project as commands (a binary project has none beyond 1 and 2); every label
        key's palette entry names its state ("Label red, next image")."""
        named = {state_keys.key_of(p, v): name for v, name in state_keys.choices(p)}
        wanted = {state_keys.key_of(p, v) for v, _ in state_keys.choices(p)[2:]} - {None}
        for key in [k for k in self._state_cmds if k not in wanted]:
            self._state_cmds.pop(key).remove()
        for key in sorted(wanted):
            if key not in self._state_cmds:
                handle = self.app.server.gui.add_command(f"Label {named[key]}, next image", hotkey=key)
                handle.on_trigger(self._queued(lambda client, k=key: self._run(client, la.label_key, k)))
                self._state_cmds[key] = handle
        for key, handle in [*self._label_cmds.items(), *self._state_cmds.items()]:
            label = f"Label {named[key]}, next image"
            if handle.label != label:
                handle.label = label

    def _more_buttons(self, tv: TabView, p) -> list[tuple[Any, int, str]]:
        """This tab's buttons of states 3 … K (made once, hidden for a project of fewer): (button, label, name)."""
        extra = state_keys.choices(p)[2:]
        while len(tv.more_btns) < len(extra):
            j = len(tv.more_btns)
            btn = tv.client.gui.add_button(f"state {j + 3}", order=tv.more_order + j / 1000)
            btn.on_click(lambda e, j=j: self._more_click(e, j))
            tv.more_btns.append(btn)
        for j, btn in enumerate(tv.more_btns):
            btn.visible = j < len(extra)
        return [(tv.more_btns[j], label, name) for j, (label, name) in enumerate(extra)]

    def _more_click(self, event, j: int) -> None:
        p = self.app.state.project
        if p is None or j + 2 >= len(state_keys.choices(p)):
            return
        self._run(event.client, la.label_current, state_keys.choices(p)[j + 2][0])

    # -- keys -----------------------------------------------------------------------------------------------------
    def _queued(self, call: Callable[[Any], None]):
        async def trigger(event) -> None:  # on viser's event loop, in the order the keys came
            self.app.in_order(call, event.client)

        return trigger

    def _command(self, label: str, key: str, fn: Callable, *args: Any) -> Any:
        handle = self.app.server.gui.add_command(label, hotkey=key)
        what = None if fn in (la.move, la.next_unlabelled, la.mark) else "labels"
        handle.on_trigger(self._queued(lambda client: self._run(client, fn, *args, what=what)))
        return handle

    # -- edits ----------------------------------------------------------------------------------------------------
    def _run(
        self, client: viser.ClientHandle | None, fn: Callable, *args: Any, what: str | None = "labels"
    ) -> Any:
        """One edit of this browser tab's view (its cursor, its range, its undo history)."""
        who = client.client_id if client is not None else None
        with self.app.lock:
            if self.app.state.project is None:
                return None
            result = self.app.edit(client, what, fn, self.app.state, *args, who=who)
            if what is None:
                self.show(who)
            return result

    def _nav(self, event) -> None:
        value = event.target.value
        if value.startswith("◀"):
            self._run(event.client, la.move, -1, what=None)
        elif value.endswith("▶"):
            self._run(event.client, la.move, 1, what=None)
        elif self._run(event.client, la.next_unlabelled, what=None) is None:
            self.app.notify(event.client, "Every image has a label", "nothing unlabelled left", seconds=3)

    def _undo(self, client) -> None:
        files = self._run(client, la.undo, what="images")
        if files == []:
            self.app.notify(client, "Nothing to undo", "no edit of this tab is left to undo", seconds=3)

    def _redo(self, client) -> None:
        files = self._run(client, la.redo, what="images")
        if files == []:
            self.app.notify(client, "Nothing to redo", "no undone edit of this tab to do again", seconds=3)

    def _range_label(self, event) -> None:
        p = self.app.state.project
        if p is None:
            return
        label = state_keys.label_named(p, event.target.value)
        if label is not ...:
            self._run(event.client, la.label_selection, label)

    def _auto(self, event) -> None:
        per_state = self.app.prepare(event.client, whole_number, self.per_state.value, "N per state", 1)
        if per_state is None:
            return
        moved = self._run(event.client, la.auto_split, per_state)
        if moved:
            self.app.notify(
                event.client,
                "Split made",
                f"{per_state} per state in D_opt, the other labelled images in D_eval (U undoes it)",
                color="green",
                seconds=4,
            )

    # -- active labelling ---------------------------------------------------------------------------------------
    def _snapshot(self):
        from studio.app.actions import work_model
        from studio.app.model_work import refuse_download, scorer_for, snapshot

        with self.app.lock:
            if self.app.state.project is None:
                return None, None
            project, spec = snapshot(self.app.state.project), work_model(self.app.state)
        refuse_download(spec)  # a re-tune or Label next never starts a silent download: Score shows it
        return project, scorer_for(spec)

    def _label_next(self, client) -> None:
        try:
            project, scorer = self._snapshot()
            if project is None:
                return
            best = self.loop.label_next(project, scorer)
        except USER_ERRORS as err:
            self.app.notify(client, "Label next: not done", str(err), color="red")
            return
        if best is None:
            self.app.notify(client, "Every image has a label", "add images to label more", seconds=3)
            return
        self._run(client, la.go_to, best.image_id, what=None)

    def _retune_worker(self) -> None:
        while True:
            self._retune_wanted.wait()
            self._retune_wanted.clear()
            try:
                project, scorer = self._snapshot()
                if project is None:
                    continue
                point = self.loop.retune(project, scorer)
            except USER_ERRORS as err:  # no weights here, a bad prompt: say so beside the plot
                self.loop.note = str(err)
                point = None
            except Exception as err:  # a bug: keep the loop alive and say so
                import traceback

                traceback.print_exc()
                self.loop.note = f"internal error: {type(err).__name__}: {err}"
                point = None
            self._show_loop(point)

    def _show_loop(self, point) -> None:
        x, y = self.loop.series()
        if len(x):
            self.loop_plot.data = (x, y) if len(x) > 1 else (np.r_[x, x + 1], np.r_[y, y])
            self.loop_plot.visible = True
        if point is not None:
            acc = "no labelled D_eval images" if point.eval_accuracy is None else f"{point.eval_accuracy:.0%}"
            random_note = " (random-weight model: means nothing)" if self._random() else ""
            self.loop_text.content = (
                f"<small>re-tuned on {point.n_labels} D_opt labels: D_eval accuracy {acc}{random_note}. "
                "Label next now ranks by these weights.</small>"
            )
        elif self.loop.note:
            self.loop_text.content = f"<small>no re-tune: {esc(self.loop.note)}</small>"

    def _random(self) -> bool:
        from studio.app.actions import work_model

        return work_model(self.app.state).startswith("tiny:")

    # -- showing --------------------------------------------------------------------------------------------------
    def refresh(self) -> None:
        self.loop = ActiveLoop()  # another project: its own curve
        self.show()
        self._retune_wanted.set()

    def changed(self, what: str) -> None:
        if what in ("images", "labels", "states", "cursor", "results"):
            self.show()
        if what in ("labels", "prompts", "model"):
            self._retune_wanted.set()

    def show(self, who: int | None | object = ...) -> None:
        """Draw one browser tab's view (`who`: its client id), or every tab's (no argument)."""
        with self.app.lock:
            if self.app.state.project is None:
                return
            self._state_keys(self.app.state.project)
            views = (
                list(self.views.values()) if who is ... else [self.views[who]] if who in self.views else []
            )
            for view in views:
                self._show(view)

    def _show(self, tv: TabView) -> None:
        state = self.app.state
        who = tv.client.client_id
        p = require(state)
        tv.pos_btn.label = f"{p.positive} [1]"
        tv.neg_btn.label = f"{p.negative} [2]"
        tv.range_label.options = state_keys.names(p)
        more = self._more_buttons(tv, p)
        for btn, label, name in more:
            key = state_keys.key_of(p, label)
            btn.label = name + (f" [{key}]" if key else "")
        entry = la.current(state, who)
        la.shown(state, entry.file if entry is not None else None, who)
        if entry is None:
            tv.where.content = "No images yet: add some in the Images tab (or drop files on the page)."
            tv.strip.visible = tv.big.visible = False
            return
        tv.strip.visible = tv.big.visible = True
        v = la.view(state, who)
        marks = {None: "", 1: "", -1: "", **{label: "" for _, label, _ in more}}
        marks[entry.label] = "✓ "
        for btn, label, name in more:
            key = state_keys.key_of(p, label)
            btn.label = marks[label] + name + (f" [{key}]" if key else "")
            btn.color = "blue" if entry.label == label else None
        first, second = (c[0] for c in state_keys.choices(p)[:2])
        tv.pos_btn.label = f"{marks.get(first, '')}{p.positive} [1]"
        tv.neg_btn.label = f"{marks.get(second, '')}{p.negative} [2]"
        tv.none_btn.label = f"{marks[None]}unlabelled [0]"
        tv.pos_btn.color = "green" if entry.label == first else None
        tv.neg_btn.color = "red" if entry.label == second else None
        tv.none_btn.color = "gray" if entry.label is None else None
        tv.where.content = (
            f"**{esc(entry.file)}** · image {v.cursor + 1} of {len(p.images)} · "
            f"**{esc(p.state_name(entry.label))}** · D_{entry.split}"
            + (f" · from {esc(entry.source)}" if getattr(entry, "source", None) else "")
            + run_note(state, entry)
            + _theirs_note(state, entry, who)
        )
        try:
            uri, width, height = self.big.get(p.image_path(entry))
            tv.big.content = big_image_html(entry.file, uri, width, height)
            if v.cursor + 1 < len(p.images):  # the next key's image, encoded while this one is looked at
                self.big.prefetch(p.image_path(p.images[v.cursor + 1]))
        except (ImageError, OSError) as err:
            tv.big.content = ""
            tv.where.content += f"\n\n⚠ cannot show it: {esc(err)}"
        chosen = {e.file for e in la.selection(state, who)} if v.anchor is not None else set()
        tv.range_text.content = (
            f"range: {len(chosen)} image(s) from the mark to the cursor"
            if chosen
            else "no range: press M (or the button) at one end, move the cursor to the other"
        )
        tv.strip.content = self._strip(state, v.cursor, chosen)

    def _strip(self, state, cursor: int, chosen: set[str]) -> str:
        """The neighbours as grid tiles: a click opens one (the page shim), the cursor's is ringed in yellow."""
        p = require(state)
        images = p.images
        start = max(0, min(cursor - STRIP // 2 + 1, len(images) - STRIP))
        names = {**dict(state_keys.choices(p)), None: "unlabelled"}
        none = g.Verdicts()
        tiles = []
        for i in range(start, min(start + STRIP, len(images))):
            e = images[i]
            try:
                uri = thumb_uri(state, e.file)
            except (ImageError, OSError):
                uri = None
            text = ("▸ " if e.file in chosen else "") + g.caption(e, names, none)
            tiles.append(
                g.tile(e, uri, text, size=TILE, here=i == cursor, color=state_keys.colour(p, e.label))
            )
        return g.grid(tiles)
