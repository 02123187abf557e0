"""The Images tab: upload images or a .zip, a gallery of thumbnails with label and split set by a click, counts.

The gallery is a fixed set of cards (one page) whose handles are updated in place, so every browser tab sees the
same page and no card flickers when a label changes. Each thumbnail carries its label and split on a coloured bar,
so the state of an image is visible without reading.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import viser

from studio.app import actions, viser_patches
from studio.app.safe import code, esc
from studio.app.server import Panel
from studio.app.state import GALLERY_FILTERS, UploadReport
from studio.imageio import ImageError
from studio.project import Project

UNLABELLED = "unlabelled"
SPLIT_OPTIONS = ("opt", "eval")
BAR_COLORS = {1: (46, 158, 84), -1: (201, 60, 60), None: (128, 128, 128)}  # RGB
BLANK = np.full((8, 8, 3), 240, np.uint8)
MAX_LINES = 12  # refused files listed in one notification


def badge(rgb: np.ndarray, text: str, label: int | None, split: str) -> np.ndarray:
    """The thumbnail with a bar on top: colour for the label, text for label and split; eval images get a
    dashed frame so the two splits differ at a glance."""
    import cv2

    h, w = rgb.shape[:2]
    bar = 18
    out = np.empty((h + bar, max(w, 96), 3), np.uint8)
    out[:] = 255
    out[bar:, :w] = rgb
    out[:bar] = BAR_COLORS[label]
    cv2.putText(out, text, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    if split == "eval":
        color = BAR_COLORS[label]
        for x in range(0, out.shape[1], 8):
            out[-3:, x : x + 4] = color
            out[bar:, :3][x : x + 4] = color
    return out


@dataclass
class Card:
    folder: viser.GuiFolderHandle
    image: viser.GuiImageHandle
    label: viser.GuiButtonGroupHandle
    split: viser.GuiButtonGroupHandle
    delete: viser.GuiButtonHandle
    file: str | None = None


def merge_reports(reports: list[UploadReport]) -> UploadReport:
    """Many files chosen or dropped at once: one report (so one notification) for all of them."""
    out = UploadReport(source=f"{len(reports)} files")
    for r in reports:
        out.added += r.added
        out.refused += r.refused if not r.error else [f"{r.source}: {r.error}"]
    return out


def upload_message(report: UploadReport) -> tuple[str, str, str]:
    """(title, body, colour) of the notification for one upload."""
    if report.error:
        return f"Refused: {report.source}", report.error + ". Nothing was added.", "red"
    lines = report.refused[:MAX_LINES]
    if len(report.refused) > MAX_LINES:
        lines.append(f"… and {len(report.refused) - MAX_LINES} more")
    n = len(report.added)
    if not report.refused:
        return f"Added {n} image{'s' if n != 1 else ''}", f"from {report.source}", "green"
    if not n:
        return f"Refused: {report.source}", "Nothing was added:\n" + "\n".join(lines), "red"
    return (
        f"Added {n} image(s) from {report.source}; {len(report.refused)} left out",
        "\n".join(lines),
        "yellow",
    )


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
        self.counts = gui.add_markdown("")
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

    # -- showing ------------------------------------------------------------------------------------------------
    def refresh(self) -> None:
        with self.app.lock:
            p = self.app.state.project
            if p is None:
                return
            for card in self.cards:
                card.label.options = (p.positive, p.negative, UNLABELLED)
            self.filter.value = self.app.state.gallery.filter
            self._show_counts(p)
            self._show_page(p)

    def changed(self, what: str) -> None:
        if what in ("images", "labels", "states"):
            self.refresh()

    def _show_counts(self, p: Project) -> None:
        c = p.counts()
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
                rgb = actions.thumb(self.app.state, entry.file).rgb
                card.image.image = badge(rgb, f"{state} | {entry.split}", entry.label, entry.split)
            except ImageError as err:
                card.image.image = BLANK
                state = f"{state} (cannot show: {err})"
            card.image.label = f"{state} · D_{entry.split}"
            card.folder.label = entry.file
            card.folder.visible = True

    # -- callbacks ----------------------------------------------------------------------------------------------
    def _uploaded(self, client: viser.ClientHandle | None, file) -> UploadReport | None:
        """One file of an upload batch (viser_patches.on_each_upload calls this in order, one file at a time); its
        labels are written with the batch's (`_batch_done`), so a file's commit does not grow with the project."""
        return self.add_one(client, file.name, file.content, save=False)

    def _batch_done(self, client: viser.ClientHandle | None, reports: list[UploadReport | None]) -> None:
        if self.app.state.project is not None and not self.app.edit(
            client, None, actions.save_uploads, self.app.state
        ):
            return  # refused or failed: said by edit (the project reloaded)
        reports = [r for r in reports if r is not None]
        if not reports:
            return
        title, body, color = upload_message(reports[0] if len(reports) == 1 else merge_reports(reports))
        self.app.notify(client, title, body, color=color, seconds=None if color != "green" else 5)

    def add_file(self, client: viser.ClientHandle | None, name: str, data: bytes) -> None:
        """One uploaded file, added and told about."""
        self._batch_done(client, [self.add_one(client, name, data)])

    def add_one(
        self, client: viser.ClientHandle | None, name: str, data: bytes, *, save: bool = True
    ) -> UploadReport | None:
        """An uploaded file: decoded and checked without the app lock, then committed under it (quickly)."""
        prepared = self.app.prepare(client, actions.prepare_upload, self.app.state, name, data)
        if prepared is None:
            return None
        with self.app.lock:
            report = self.app.edit(client, None, actions.commit_upload, self.app.state, prepared, save=save)
            if report is None:
                return None
            if report.added:
                view = self.app.state.gallery
                view.filter = "all"
                p = self.app.state.project
                index = [e.file for e in p.images].index(report.added[0])
                view.page = index // view.page_size
                self.app.changed("images")
        return report

    def _label(self, event, card: Card) -> None:
        p = self.app.state.project
        if card.file is None or p is None:
            return
        value = event.target.value
        label = {p.positive: 1, p.negative: -1}.get(value)
        if value not in (p.positive, p.negative, UNLABELLED):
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
        if self.app.edit(event.client, "images", actions.delete_image, self.app.state, file) is not None:
            self.app.notify(
                event.client, "Deleted", f"{file} moved to .trash/ (Restore in the Trash folder)", seconds=4
            )

    def _restore(self, event) -> None:
        with self.app.lock:
            file = self.app.edit(event.client, "images", actions.restore_last, self.app.state)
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
