"""The Label tab: one large current image, a dense strip of its neighbours, one key per action.

GUI images in viser have no click events, so the view is driven by a cursor and the keyboard, through viser's
command API (`gui.add_command(hotkey=...)`, viser 1.1.1; also in the command palette, Ctrl/Cmd+K):

    1 / 2 / 0   label positive / negative / unlabelled, and go to the next image
    → / ←       next / previous image          N   next unlabelled image
    S           switch the split (D_opt ↔ D_eval)   U   undo the last edit of this view
    M           mark one end of a range (the cursor is the other); the range buttons then label or split it all
    L           label next: go to the unlabelled image the latest re-tune's weights are least sure of

Hotkeys arrive in order on viser's event loop and are handed to one worker thread, so a fast typist's keys are
applied in the order typed (the thread pool viser uses for plain callbacks could reorder them). The logic lives in
studio.app.labelling_actions; this module only shows it.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from studio.app import labelling_actions as la
from studio.app.actions import require, thumb, whole_number
from studio.app.active_work import ActiveLoop
from studio.app.images_panel import BAR_COLORS
from studio.app.safe import esc
from studio.app.server import USER_ERRORS, Panel
from studio.imageio import ImageError, read_image

BIG = 440  # px, the current image's longer side
TILE = 96  # px, a neighbour in the strip
STRIP = 12  # neighbours shown (two rows of six)
CURSOR = (255, 200, 0)


def _fit(rgb: np.ndarray, side: int) -> np.ndarray:
    import cv2

    h, w = rgb.shape[:2]
    scale = side / max(h, w)
    return cv2.resize(rgb, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)


def tile(
    rgb: np.ndarray | None, label: int | None, split: str, *, here: bool = False, chosen: bool = False
) -> np.ndarray:
    """A neighbour: the picture in a frame of its label's colour (dashed for D_eval), yellow under the cursor."""
    out = np.full((TILE, TILE, 3), 250, np.uint8)
    border = 6 if here else 4
    out[:] = CURSOR if here else BAR_COLORS[label]
    if split == "eval" and not here:
        out[::8] = 250
    inner = TILE - 2 * border
    out[border:-border, border:-border] = 240
    if rgb is not None:
        small = _fit(rgb, inner)
        y, x = (inner - small.shape[0]) // 2 + border, (inner - small.shape[1]) // 2 + border
        out[y : y + small.shape[0], x : x + small.shape[1]] = small
    if chosen:
        out[-border - 8 : -border, border : border + 8] = (40, 90, 220)  # in the range
    return out


class LabellingPanel(Panel):
    def build(self) -> None:
        gui = self.gui
        self.where = gui.add_markdown("")
        self.big = gui.add_image(np.full((8, 8, 3), 240, np.uint8), label=None, format="jpeg")
        self.pos_btn = gui.add_button("positive [1]")
        self.neg_btn = gui.add_button("negative [2]")
        self.none_btn = gui.add_button("unlabelled [0]")
        self.nav = gui.add_button_group("Go", ("◀ [←]", "next unlabelled [N]", "[→] ▶"))
        self.next_btn = gui.add_button(
            "Label next: the image the weights are least sure of [L]", color="blue"
        )
        self.split_btn = gui.add_button("Switch split [S]")
        self.undo_btn = gui.add_button("Undo [U]", color="gray")
        self.strip = gui.add_image(np.full((8, 8, 3), 240, np.uint8), label=None, format="jpeg")
        with gui.add_folder("Range and bulk", expand_by_default=True):
            self.range_text = gui.add_markdown("")
            self.mark_btn = gui.add_button("Mark range start here [M]")
            self.range_label = gui.add_button_group("Label range", ("positive", "negative", "unlabelled"))
            self.range_split = gui.add_button_group("Range to", ("D_opt", "D_eval"))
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
                aspect=1.8,
                visible=False,
            )
        with gui.add_folder("Auto split", expand_by_default=False):
            self.per_state = gui.add_number("N per state", 10, min=1, step=1)
            self.auto_btn = gui.add_button("Auto split: N per state to D_opt, the rest to D_eval")
        gui.add_markdown(
            "<small>Keys: 1 / 2 / 0 label and move on · ← → move · N next unlabelled · S switch split · U undo · "
            "M range start. Also in the command palette (Ctrl/Cmd+K).</small>"
        )

        self.pos_btn.on_click(lambda e: self._run(e.client, la.label_current, 1))
        self.neg_btn.on_click(lambda e: self._run(e.client, la.label_current, -1))
        self.none_btn.on_click(lambda e: self._run(e.client, la.label_current, None))
        self.nav.on_click(self._nav)
        self.split_btn.on_click(lambda e: self._run(e.client, la.switch_split))
        self.undo_btn.on_click(lambda e: self._undo(e.client))
        self.mark_btn.on_click(lambda e: self._run(e.client, la.mark, what=None))
        self.range_label.on_click(self._range_label)
        self.range_split.on_click(
            lambda e: self._run(e.client, la.split_selection, "opt" if e.target.value == "D_opt" else "eval")
        )
        self.auto_btn.on_click(self._auto)
        self.next_btn.on_click(lambda e: self._label_next(e.client))
        self.loop = ActiveLoop()
        self._retune_wanted = threading.Event()
        threading.Thread(target=self._retune_worker, name="studio-retune", daemon=True).start()
        self._keys: queue.Queue = queue.Queue()
        threading.Thread(target=self._key_worker, name="studio-hotkeys", daemon=True).start()
        for label, key, fn, args in (
            ("Label positive, next image", "1", la.label_current, (1,)),
            ("Label negative, next image", "2", la.label_current, (-1,)),
            ("Mark unlabelled, next image", "0", la.label_current, (None,)),
            ("Next image", "arrowright", la.move, (1,)),
            ("Previous image", "arrowleft", la.move, (-1,)),
            ("Next unlabelled image", "N", la.next_unlabelled, ()),
            ("Switch split (D_opt / D_eval)", "S", la.switch_split, ()),
            ("Mark range start", "M", la.mark, ()),
        ):
            self._command(label, key, fn, *args)
        nxt = self.app.server.gui.add_command("Label next: the most informative image", hotkey="L")
        nxt.on_trigger(self._queued(lambda client: self._label_next(client)))
        undo = self.app.server.gui.add_command("Undo the last label edit", hotkey="U")
        undo.on_trigger(self._queued(lambda client: self._undo(client)))

    # -- keys -----------------------------------------------------------------------------------------------------
    def _queued(self, call: Callable[[Any], None]):
        async def trigger(event) -> None:  # on viser's event loop, in the order the keys came
            self._keys.put((call, event.client))

        return trigger

    def _command(self, label: str, key: str, fn: Callable, *args: Any) -> None:
        handle = self.app.server.gui.add_command(label, hotkey=key)
        what = None if fn in (la.move, la.next_unlabelled, la.mark) else "labels"
        handle.on_trigger(self._queued(lambda client: self._run(client, fn, *args, what=what)))

    def _key_worker(self) -> None:
        while True:
            call, client = self._keys.get()
            try:
                call(client)
            except Exception:  # a bug must not stop the keys after it
                import traceback

                traceback.print_exc()

    # -- edits ----------------------------------------------------------------------------------------------------
    def _run(
        self, client: viser.ClientHandle | None, fn: Callable, *args: Any, what: str | None = "labels"
    ) -> Any:
        with self.app.lock:
            if self.app.state.project is None:
                return None
            result = self.app.edit(client, what, fn, self.app.state, *args)
            if what is None:
                self.show()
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
        files = self._run(client, la.undo)
        if files == []:
            self.app.notify(
                client, "Nothing to undo", "no label edit of this view is left to undo", seconds=3
            )

    def _range_label(self, event) -> None:
        p = self.app.state.project
        if p is None:
            return
        label = {p.positive: 1, p.negative: -1}.get(event.target.value)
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
        if what in ("images", "labels", "states", "cursor"):
            self.show()
        if what in ("labels", "prompts", "model"):
            self._retune_wanted.set()

    def show(self) -> None:
        with self.app.lock:
            state = self.app.state
            if state.project is None:
                return
            p = require(state)
            self.pos_btn.label = f"{p.positive} [1]"
            self.neg_btn.label = f"{p.negative} [2]"
            self.range_label.options = (p.positive, p.negative, "unlabelled")
            entry = la.current(state)
            if entry is None:
                self.where.content = "No images yet: add some in the Images tab (or drop files on the page)."
                self.strip.visible = self.big.visible = False
                return
            self.strip.visible = self.big.visible = True
            v = la.view(state)
            marks = {None: "", 1: "", -1: ""}
            marks[entry.label] = "✓ "
            self.pos_btn.label = f"{marks[1]}{p.positive} [1]"
            self.neg_btn.label = f"{marks[-1]}{p.negative} [2]"
            self.none_btn.label = f"{marks[None]}unlabelled [0]"
            self.pos_btn.color = "green" if entry.label == 1 else None
            self.neg_btn.color = "red" if entry.label == -1 else None
            self.none_btn.color = "gray" if entry.label is None else None
            self.where.content = (
                f"**{esc(entry.file)}** · image {v.cursor + 1} of {len(p.images)} · "
                f"**{esc(p.state_name(entry.label))}** · D_{entry.split}"
                + (f" · from {esc(entry.source)}" if getattr(entry, "source", None) else "")
            )
            try:
                self.big.image = _fit(read_image(p.image_path(entry)), BIG)
            except ImageError as err:
                self.big.image = np.full((8, 8, 3), 240, np.uint8)
                self.where.content += f"\n\n⚠ cannot show it: {esc(err)}"
            chosen = {e.file for e in la.selection(state)} if v.anchor is not None else set()
            self.range_text.content = (
                f"range: {len(chosen)} image(s) from the mark to the cursor"
                if chosen
                else "no range: press M (or the button) at one end, move the cursor to the other"
            )
            self.strip.image = self._strip(state, v.cursor, chosen)

    def _strip(self, state, cursor: int, chosen: set[str]) -> np.ndarray:
        images = require(state).images
        start = max(0, min(cursor - STRIP // 2 + 1, len(images) - STRIP))
        tiles = []
        for i in range(start, start + STRIP):
            if i >= len(images):
                tiles.append(np.full((TILE, TILE, 3), 255, np.uint8))
                continue
            e = images[i]
            try:
                rgb = thumb(state, e.file).rgb
            except ImageError:
                rgb = None
            tiles.append(tile(rgb, e.label, e.split, here=i == cursor, chosen=e.file in chosen))
        rows = [np.concatenate(tiles[r : r + 6], axis=1) for r in range(0, STRIP, 6)]
        return np.concatenate(rows, axis=0)
