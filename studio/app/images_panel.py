"""The Images tab: upload images or a .zip, a grid of every image to click and select, counts, and cards.

The grid is each browser tab's own (`GridView`, on `client.gui`): its sort, filter, tile size and selection. A
click on a tile opens it in the Label tab, shift-click selects a run of tiles, ctrl/cmd-click adds or removes one
(the page shim in studio.app.viser_patches sends the clicks; studio.app.labelling_actions.pick applies them), and
one bulk label, split or delete acts on the whole selection as one undo step. Below it, the cards (one page of
images with their buttons) are shared by every tab and updated in place.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np
import viser

from studio.app import actions, state_keys, upload_actions, viser_patches
from studio.app import grid as g
from studio.app import labelling_actions as la
from studio.app.safe import code, esc
from studio.app.server import Panel
from studio.app.state import GALLERY_FILTERS, UploadReport
from studio.app.upload_notice import BatchProgress, merge_reports, upload_message
from studio.imageio import ImageError
from studio.project import Project

UNLABELLED = "unlabelled"
SPLIT_OPTIONS = ("opt", "eval")
BAR_COLORS = {1: (46, 158, 84), -1: (201, 60, 60), None: (128, 128, 128)}  # RGB
BLANK = np.full((8, 8, 3), 240, np.uint8)
#: A batch whose last files never come (viser refused them on the way) is summed up after this long without one.
BATCH_GIVE_UP_S = 15.0
#: While a batch arrives, the gallery and grids are redrawn every this many files (and after the last).
BATCH_REDRAW_EVERY = 10


def badge(
    rgb: np.ndarray, text: str, label: int | None, split: str, color: tuple[int, int, int] | None = None
) -> np.ndarray:
    """The thumbnail with a bar on top: colour for the label, text for label and split; eval images get a
    dashed frame so the two splits differ at a glance."""
    import cv2

    h, w = rgb.shape[:2]
    bar = 18
    out = np.empty((h + bar, max(w, 96), 3), np.uint8)
    out[:] = 255
    out[bar:, :w] = rgb
    color = BAR_COLORS[label] if color is None else color  # K states: the state's own (studio.app.state_keys)
    out[:bar] = color
    cv2.putText(out, text, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    if split == "eval":
        for x in range(0, out.shape[1], 8):
            out[-3:, x : x + 4] = color
            out[bar:, :3][x : x + 4] = color
    return out


def who_of(client: viser.ClientHandle | None) -> int | None:
    """The browser tab an edit came from (its undo history), None for a caller without one."""
    return client.client_id if client is not None else None


@dataclass
class GridView:
    """One browser tab's grid: its controls, its tiles, and the files in the order it shows them."""

    client: viser.ClientHandle
    sort: viser.GuiDropdownHandle
    filter: viser.GuiDropdownHandle
    size: viser.GuiSliderHandle
    selection: viser.GuiMarkdownHandle
    bulk_label: viser.GuiButtonGroupHandle
    bulk_split: viser.GuiButtonGroupHandle
    bulk_other: viser.GuiButtonGroupHandle
    tiles: viser.GuiHtmlHandle
    order: list[str] = field(default_factory=list)
    auto_split: viser.GuiButtonHandle | None = None  # beside the grid: D_opt N per state, drawn afresh
    stale: bool = False  # a change came while another tab was shown: drawn when the Images tab is (tab_shown)


@dataclass
class Card:
    folder: viser.GuiFolderHandle
    image: viser.GuiImageHandle
    label: viser.GuiButtonGroupHandle
    split: viser.GuiButtonGroupHandle
    delete: viser.GuiButtonHandle
    file: str | None = None
    #: what its picture was drawn from (file, state, split, pixels' hash, colour): the same is not redrawn
    drawn: tuple | None = None


class ImagesPanel(Panel):
    def build(self) -> None:
        gui = self.gui
        self.upload = gui.add_upload_button(
            "Add an image or a .zip of images",
            mime_type="image/*,.zip,application/zip",
            icon=viser.Icon.UPLOAD,
        )
        self.help = gui.add_markdown(
            "<small>Choose many files at once, or drop them anywhere on the page; a .zip brings a folder (sub-folders named after a state label their images; "
            "`opt/` and `eval/` set the split).</small>"
        )
        self.counts = gui.add_markdown("")  # each browser tab's grid goes just after it (connect)
        self.grids: dict[int, GridView] = {}
        self.app.on_channel("pick", self._pick)
        self.app.on_channel("batch", self._batch_started, at_once=True)
        self.app.on_channel("bulk", self._bulk_key)
        self.batches: dict[int, BatchProgress] = {}  # a browser tab's upload of many files, while it arrives
        with gui.add_folder("Trash", expand_by_default=False, visible=False) as self.trash_folder:
            self.trash_text = gui.add_markdown("")
            self.restore_btn = gui.add_button("Restore last deleted")
            self.empty_btn = gui.add_button("Empty trash (deletions become final)", color="red")
        self.filter = gui.add_dropdown("Show", GALLERY_FILTERS, initial_value="all")
        self.pager = gui.add_button_group("Page", ("◀ previous", "next ▶"))
        self.page_text = gui.add_markdown("")
        self.cards: list[Card] = []
        for i in range(self.app.state.gallery.page_size):
            with gui.add_folder(f"image {i + 1}", visible=False) as folder:
                image = gui.add_image(BLANK, label=None, format="jpeg")
                label = gui.add_button_group("Label", ("positive", "negative", UNLABELLED))
                split = gui.add_button_group("Split", SPLIT_OPTIONS)
                delete = gui.add_button("Delete (moved to .trash/)", color="gray")
            card = Card(folder, image, label, split, delete)
            label.on_click(lambda e, c=card: self._label(e, c))
            split.on_click(lambda e, c=card: self._split(e, c))
            delete.on_click(lambda e, c=card: self._delete(e, c))
            self.cards.append(card)

        viser_patches.on_each_upload(self.app.server, self.upload, self._uploaded, self._batch_done)
        self.filter.on_update(self._filter)
        self.pager.on_click(self._page)
        self.restore_btn.on_click(self._restore)
        self.empty_btn.on_click(self._empty)

    def connect(self, client: viser.ClientHandle) -> None:
        gui = client.gui
        order = iter(self.counts.order + k / 100 for k in range(1, 99))
        gui.add_markdown(
            "**Grid** <small>— click a tile to open it in the Label tab · shift-click selects a run of tiles · "
            "ctrl/cmd-click adds or removes one · then one bulk edit for all of them (U undoes it)</small>",
            order=next(order),
        )
        view = GridView(
            client=client,
            sort=gui.add_dropdown("Sort", g.GRID_SORTS, initial_value=g.GRID_SORTS[0], order=next(order)),
            filter=gui.add_dropdown(
                "Only", g.grid_filters(self._states()), initial_value="all", order=next(order)
            ),
            size=gui.add_slider("Tile size", min=64, max=256, step=16, initial_value=128, order=next(order)),
            selection=gui.add_markdown("", order=next(order)),
            bulk_label=gui.add_button_group(
                "Label selected", ("positive", "negative", UNLABELLED), order=next(order)
            ),
            bulk_split=gui.add_button_group("Split selected", ("D_opt", "D_eval"), order=next(order)),
            bulk_other=gui.add_button_group(
                "Selected", ("delete (to .trash/)", "clear selection"), order=next(order)
            ),
            tiles=gui.add_html("", order=next(order)),
        )
        view.auto_split = gui.add_button(
            "Auto split: N per state to D_opt, the rest to D_eval",
            hint="labels keep D_opt balanced already; this draws every labelled image's split afresh "
            "(and forgets the splits chosen by hand)",
            order=view.tiles.order - 0.001,
        )
        view.auto_split.on_click(self._auto_split)
        for handle in (view.sort, view.filter, view.size):
            handle.on_update(lambda _e, cid=client.client_id: self.show_grid(cid))
        view.bulk_label.on_click(lambda e: self._bulk_label(e))
        view.bulk_split.on_click(
            lambda e: self._bulk(e, "labels", la.split_picked, "opt" if e.target.value == "D_opt" else "eval")
        )
        view.bulk_other.on_click(lambda e: self._bulk_other(e))
        with self.app.lock:
            self.grids[client.client_id] = view
            self.show_grid(client.client_id)

    def disconnect(self, client_id: int) -> None:
        self.grids.pop(client_id, None)

    # -- the grid -------------------------------------------------------------------------------------------------
    def _uri(self, file: str) -> str | None:
        try:
            return actions.thumb_uri(self.app.state, file)
        except (ImageError, OSError):
            return None

    def verdicts(self) -> g.Verdicts:
        r = self.app.state.results
        return g.Verdicts() if r is None else g.Verdicts(dict(r.p), dict(r.verdict), r.unsure_mark)

    def show_grid(self, client_id: int | None = None) -> None:
        """Draw one browser tab's grid (every tab's with no argument)."""
        with self.app.lock:
            p = self.app.state.project
            if p is None:
                return
            ids = list(self.grids) if client_id is None else [client_id]
            verdicts = self.verdicts()
            names = {**dict(state_keys.choices(p)), None: UNLABELLED}
            for cid in ids:
                view = self.grids.get(cid)
                if view is None:
                    continue
                if not self.app.shows(cid, "Images"):  # drawn when that tab shows the Images tab (tab_shown)
                    view.stale = True
                    continue
                view.stale = False
                try:
                    self._draw_grid(cid, view, p, verdicts, names)
                except (
                    RuntimeError
                ) as err:  # the tab closed mid-draw: viser removed its widgets before telling us
                    if "removed" not in str(err):
                        raise
                    self.grids.pop(cid, None)

    def _states(self) -> list[tuple[object, str]]:
        p = self.app.state.project
        return state_keys.choices(p) if p is not None else [(1, "positive"), (-1, "negative")]

    def tab_shown(self, client: viser.ClientHandle, names: list[str]) -> None:
        """A label key on the Label tab left this tab's grid as it was: drawn now that its Images tab shows."""
        view = self.grids.get(client.client_id)
        if view is not None and view.stale and "Images" in names:
            self.show_grid(client.client_id)

    def _draw_grid(self, cid: int, view, p: Project, verdicts: g.Verdicts, names: dict) -> None:
        """One tab's grid: its sort and filter, its selection, the tiles."""
        view.bulk_label.options = state_keys.names(p)
        states = state_keys.choices(p)
        filters = g.grid_filters(states)  # one per state of this project, by its name
        if tuple(view.filter.options) != filters:
            view.filter.options = filters
        for handle, offered in ((view.sort, g.GRID_SORTS), (view.filter, filters)):
            if (
                handle.value not in offered
            ):  # another project's state, or never from the page (the guard refuses
                handle.value = offered[
                    0
                ]  # it): back to the default, so no bad value breaks every later redraw
        entries = g.arrange(
            p.images, view.sort.value, view.filter.value, verdicts, bool(p.more_states), states
        )
        view.order = [e.file for e in entries]
        lv = la.view(self.app.state, cid)
        chosen = set(lv.selected)
        size = int(view.size.value)
        tiles = [
            g.tile(
                e,
                self._uri(e.file),
                g.caption(e, names, verdicts),
                size=size,
                selected=e.file in chosen,
                here=e.file == lv.file,
                color=state_keys.colour(p, e.label),
            )
            for e in entries[: g.MAX_TILES]
        ]
        view.tiles.content = g.grid(tiles, max(0, len(entries) - g.MAX_TILES))
        n = len(lv.selected)
        view.selection.content = (
            f"**{n} selected** (1 / 2 / 0 label them)" if n else "nothing selected: click a tile"
        ) + f" · {len(entries)} of {len(p.images)} image(s) shown"

    def _pick(self, client: viser.ClientHandle, payload: str) -> None:
        """A click on a tile (the page shim's "pick|MODE|FILE"), in the order clicks and keys came."""
        mode, _, file = payload.partition("|")
        cid = client.client_id
        view = self.grids.get(cid)
        with self.app.lock:
            order = view.order if view is not None else []
            if self.app.edit(client, None, la.pick, self.app.state, file, mode, order, who=cid) is None:
                return
            if mode == "open":
                self.app.changed("cursor")  # the Label tab of this browser tab shows it
            else:
                self.show_grid(cid)

    def _bulk_key(self, client: viser.ClientHandle, key: str) -> None:
        """1 / 2 / 0 (K states: 1 … K / 0) pressed on the Images tab: the grid's selection labelled at once
        (nothing selected: said)."""
        with self.app.lock:
            if self.app.state.project is None:
                return
            label = state_keys.label_of_key(self.app.state.project, key)
            if label is ...:
                return
            self.app.edit(client, "labels", la.label_picked, self.app.state, label, who=client.client_id)

    def _bulk_label(self, event) -> None:
        p = self.app.state.project
        if p is None:
            return
        label = state_keys.label_named(p, event.target.value)
        if label is not ...:
            self._bulk(event, "labels", la.label_picked, label)

    def _bulk_other(self, event) -> None:
        if event.target.value.startswith("clear"):
            with self.app.lock:
                la.clear_selection(self.app.state, who_of(event.client))
                self.show_grid(who_of(event.client))
            return
        gone = self._bulk(event, "images", la.delete_picked)
        if gone:
            self.app.notify(
                event.client,
                "Deleted",
                f"{len(gone)} image(s) moved to .trash/ (U or Ctrl/Cmd+Z undoes it)",
                seconds=4,
            )

    def _auto_split(self, event) -> None:
        """The grid's Auto split: the project's N per state (balance.opt_per_state) to D_opt, drawn afresh."""
        from studio.app.balance import opt_per_state

        with self.app.lock:
            p = self.app.state.project
            if p is None:
                return
            n = opt_per_state(p)
            if self._bulk(event, "labels", la.auto_split, n) is not None:
                self.app.notify(
                    event.client,
                    "Split made",
                    f"{n} per state in D_opt, the other labelled images in D_eval (U undoes it)",
                    color="green",
                )

    def _bulk(self, event, what: str, fn, *args):
        with self.app.lock:
            if self.app.state.project is None:
                return None
            return self.app.edit(event.client, what, fn, self.app.state, *args, who=who_of(event.client))

    # -- showing ------------------------------------------------------------------------------------------------
    def refresh(self) -> None:
        with self.app.lock:
            p = self.app.state.project
            if p is None:
                return
            for card in self.cards:
                card.label.options = state_keys.names(p)
            self.filter.value = self.app.state.gallery.filter
            self._show_counts(p)
            self._show_page(p)
            self.show_grid()

    def changed(self, what: str) -> None:
        if what in ("images", "labels", "states"):
            self.refresh()  # the grids too
        elif what in ("results", "cursor"):
            self.show_grid()

    def _show_counts(self, p: Project) -> None:
        c = p.counts()
        if p.more_states:  # K states: a column each
            cols = [*p.states, UNLABELLED]
            rows = [
                "| | " + " | ".join(esc(n) for n in cols) + " |",
                "| --- " * (len(cols) + 1) + "|",
                *(f"| D_{s} | " + " | ".join(str(c[s][n]) for n in cols) + " |" for s in ("opt", "eval")),
            ]
        else:
            rows = [
                f"| | {esc(p.positive)} (+1) | {esc(p.negative)} (−1) | unlabelled |",
                "| --- | --- | --- | --- |",
                *(
                    f"| D_{s} | {c[s]['positive']} | {c[s]['negative']} | {c[s]['unlabelled']} |"
                    for s in ("opt", "eval")
                ),
            ]
        text = "\n".join(rows)
        warning = p.balance_warning()
        if warning:
            text += f"\n\n⚠ **{esc(warning)}.**"
        if p.problems:
            text += f"\n\n⚠ {len(p.problems)} image(s) left out when the project was opened: " + "; ".join(
                esc(why) for _, why in p.problems[:5]
            )
        self.counts.content = text
        n_trash = actions.trash_count(p)
        self.trash_folder.visible = n_trash > 0
        self.trash_folder.label = f"Trash ({n_trash})"
        self.trash_text.content = (
            f"{n_trash} deleted image(s) wait in {code(p.root / '.trash')}; restoring brings back the last one deleted "
            "this session with its label."
        )

    def _show_page(self, p: Project) -> None:
        entries, total, pages = actions.visible_images(self.app.state)
        view = self.app.state.gallery
        first = view.page * view.page_size
        self.page_text.content = (
            f"page {view.page + 1} of {pages} · images {first + 1 if entries else 0}–{first + len(entries)} of {total}"
            + ("" if view.filter == "all" else f" ({esc(view.filter)})")
        )
        for card, entry in zip(self.cards, [*entries, *[None] * len(self.cards)], strict=False):
            if entry is None:
                card.file = None
                card.folder.visible = False
                continue
            card.file = entry.file
            state = p.state_name(entry.label)
            try:
                t = actions.thumb(self.app.state, entry.file)
                colour = state_keys.colour_rgb(p, entry.label)
                drawn = (entry.file, state, entry.split, t.content_hash, colour)
                if card.drawn != drawn:  # a label key changes one card of the page: the others stay as sent
                    card.image.image = badge(
                        t.rgb, f"{state} | {entry.split}", entry.label, entry.split, colour
                    )
                    card.drawn = drawn
            except ImageError as err:
                card.image.image = BLANK
                card.drawn = None
                state = f"{state} (cannot show: {err})"
            card.image.label = f"{state} · D_{entry.split}"
            card.folder.label = entry.file
            card.folder.visible = True

    # -- callbacks ----------------------------------------------------------------------------------------------
    def _batch_started(self, client: viser.ClientHandle, payload: str) -> None:
        """The page shim's "batch|N": N files are on their way from this tab."""
        try:
            total = int(payload)
        except ValueError:
            return
        if total > 1:
            self.batches[client.client_id] = BatchProgress(total)

    def _uploaded(self, client: viser.ClientHandle | None, file) -> UploadReport | None:
        """One file of an upload batch (viser_patches.on_each_upload calls this in order, one file at a time); its
        labels are written with the batch's (`_batch_done`), so a file's commit does not grow with the project."""
        batch = self.batches.get(client.client_id) if client is not None else None
        last = batch is None or batch.done + 1 >= batch.total or (batch.done + 1) % BATCH_REDRAW_EVERY == 0
        report = self.add_one(client, file.name, file.content, save=False, tell=last)
        if batch is not None and client is not None:
            batch.done += 1
            batch.last = time.monotonic()
            line = f"{batch.done} of {batch.total}"
            if batch.note is None:
                batch.note = client.add_notification(
                    f"Uploading {batch.total} files", line, loading=True, with_close_button=False
                )
            else:
                batch.note.body = line
        return report

    def _batch_done(self, client: viser.ClientHandle | None, reports: list[UploadReport | None]) -> None:
        """The files that came together (on_each_upload: none for a moment); one notice per batch the tab sent."""
        if self.app.state.project is not None and not self.app.edit(
            client, None, upload_actions.save_uploads, self.app.state
        ):
            return  # refused or failed: said by edit (the project reloaded)
        batch = self.batches.get(client.client_id) if client is not None else None
        if batch is None:
            self._summarise(client, reports, None)
            return
        batch.reports += reports
        if (
            batch.done < batch.total
        ):  # more of this tab's files are still on their way: one notice when all are in
            timer = threading.Timer(BATCH_GIVE_UP_S, self._give_up, (client, batch))
            timer.daemon = True
            timer.start()
            return
        self._end_batch(client, batch)

    def _give_up(self, client: viser.ClientHandle, batch: BatchProgress) -> None:
        """Files of the batch that never came (refused by viser on the way): say what did."""
        if self.batches.get(client.client_id) is batch and time.monotonic() - batch.last >= BATCH_GIVE_UP_S:
            self._end_batch(client, batch)

    def _end_batch(self, client: viser.ClientHandle, batch: BatchProgress) -> None:
        if self.batches.get(client.client_id) is not batch:
            return
        del self.batches[client.client_id]
        if batch.note is not None:
            batch.note.remove()
        if batch.done < batch.total and batch.done % BATCH_REDRAW_EVERY:  # some never came: draw what did
            with self.app.lock:
                self.app.changed("images")
        self._summarise(client, batch.reports, batch)

    def _summarise(self, client, reports: list[UploadReport | None], batch: BatchProgress | None) -> None:
        reports = [r for r in reports if r is not None]
        if not reports:
            return
        with self.app.lock:  # the whole batch is one undo step of the tab that sent it
            la.uploaded(self.app.state, [f for r in reports for f in r.added], who_of(client))
        title, body, color = upload_message(reports[0] if len(reports) == 1 else merge_reports(reports))
        if batch is not None:
            missing = batch.total - batch.done
            if missing > 0:
                body += f"\n{missing} of the {batch.total} files never arrived (refused on the way)"
                color = "yellow" if color == "green" else color
            body += f"\n({batch.total} files in {time.monotonic() - batch.started:.1f} s)"
        self.app.notify(client, title, body, color=color, seconds=None if color != "green" else 5)

    def add_file(self, client: viser.ClientHandle | None, name: str, data: bytes) -> None:
        """One uploaded file, added and told about."""
        self._batch_done(client, [self.add_one(client, name, data)])

    def add_one(
        self,
        client: viser.ClientHandle | None,
        name: str,
        data: bytes,
        *,
        save: bool = True,
        tell: bool = True,
    ) -> UploadReport | None:
        """An uploaded file: decoded and checked without the app lock, then committed under it (quickly). `save`
        False leaves labels.json to the batch's end (`upload_actions.save_uploads`); `tell` False leaves the other panels
        to be told once for a whole batch (redrawing every grid per file is what made a batch slow)."""
        prepared = self.app.prepare(client, upload_actions.prepare_upload, self.app.state, name, data)
        if prepared is None:
            return None
        with self.app.lock:
            report = self.app.edit(
                client, None, upload_actions.commit_upload, self.app.state, prepared, save=save
            )
            if report is None:
                return None
            if report.added:
                view = self.app.state.gallery
                view.filter = "all"
                p = self.app.state.project
                index = [e.file for e in p.images].index(report.added[0])
                view.page = index // view.page_size
                if tell:
                    self.app.changed("images")
        return report

    def _label(self, event, card: Card) -> None:
        p = self.app.state.project
        if card.file is None or p is None:
            return
        value = event.target.value
        label = state_keys.label_named(p, value)
        if label is ...:
            return
        self.app.edit(event.client, "labels", actions.set_label, self.app.state, card.file, label)

    def _split(self, event, card: Card) -> None:
        if card.file is None:
            return
        self.app.edit(
            event.client, "labels", actions.set_split, self.app.state, card.file, event.target.value
        )

    def _delete(self, event, card: Card) -> None:
        if card.file is None:
            return
        file = card.file
        who = who_of(event.client)
        if self.app.edit(event.client, "images", la.delete, self.app.state, [file], who=who) is not None:
            self.app.notify(
                event.client, "Deleted", f"{file} moved to .trash/ (U or Ctrl/Cmd+Z undoes it)", seconds=4
            )

    def _restore(self, event) -> None:
        with self.app.lock:
            file = self.app.edit(
                event.client, "images", la.restore_last, self.app.state, who=who_of(event.client)
            )
        if file:
            self.app.notify(event.client, "Restored", file, color="green", seconds=4)
        else:
            self.app.notify(
                event.client, "Nothing to restore", "no image was deleted in this session", seconds=4
            )

    def _empty(self, event) -> None:
        n = self.app.edit(event.client, "images", actions.empty_trash, self.app.state)
        if n is not None:
            self.app.notify(event.client, "Trash emptied", f"{n} image(s) deleted for good", seconds=4)

    def _filter(self, event) -> None:
        if event.client is None:
            return
        with self.app.lock:
            self.app.state.gallery.filter = self.filter.value
            self.app.state.gallery.page = 0
            self.refresh()

    def _page(self, event) -> None:
        with self.app.lock:
            self.app.state.gallery.page += -1 if event.target.value.startswith("◀") else 1
            self.refresh()
