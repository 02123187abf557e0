"""The Prompts tab: the templates of each task kind in a text box, a live preview of what they expand to, extras.

A template with an error is never saved over the last good one, and its text stays in the box: the error is shown
under it with the caret at the column at fault, and the project on disk keeps the templates that expand.

Each browser tab types in its own box (on `client.gui`): a shared box would send every keystroke of one tab into
the other's box while it types, and garble both. Two tabs typing at once are merged keystroke by keystroke
(studio.app.text_merge: each box's change is moved past the other's edits, so no key is lost; issue 31 saw 10 keys
give 6 on disk when the later edit was refused). Every value a box sends is merged in the order it was sent
(`App.hear_values`: viser's callbacks run in a pool, and skip a value equal to the last). A box that has been still
for IDLE_S is pushed the merged text, tagged with the box's text it was made from: the page shows it only if the
box still holds that text, and says which it kept (studio.app.viser_page), so a push can never overwrite a keystroke
on its way — under load, a push made while a key was in flight once wiped that key and, on the next key, the other
tab's (issue 31, CI of 2026-12-21). Every box equals the file within a second of the last key.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field

import viser

from studio.app import actions
from studio.app.safe import code, esc
from studio.app.server import Panel
from studio.app.text_merge import SharedDoc, marked, unmarked
from studio.prompts import Prompt

KIND_NAMES = {"vqa": "VQA (yes/no questions)", "itr": "ITR (image-text matching)"}
MAX_ROWS = 60
#: A box still for this long is shown the merged text (never while its tab types).
IDLE_S = 0.6
#: A push the page has not answered within this long is made again (its answer may be lost to the page's throttle).
RETRY_S = 1.0
SYNTAX = (
    "<small>One template per line. `[positive, negative]`: the state slot (exactly one per template); "
    "`{a, b, }`: alternatives (an empty one leaves the word out). Each choice of the other slots makes one "
    "*pair*: the prompt for each state.</small>"
)


def summary(prompts: list[Prompt], positive: str, negative: str, states: list[str] | None = None) -> str:
    """ "**12 prompts** · 6 open (+1) · 6 closed (−1) · 6 pairs"; `states` (K > 2): a count per state."""
    if states:
        groups = len({p.pair for p in prompts if p.pair is not None})
        extras = sum(p.pair is None for p in prompts)
        per = " · ".join(f"{sum(p.state == k for p in prompts)} {esc(n)}" for k, n in enumerate(states))
        return f"**{len(prompts)} prompts** · {per} · {groups} groups" + (
            f" · {extras} extra" if extras else ""
        )
    n_pos = sum(p.polarity > 0 for p in prompts)
    pairs = len({p.pair for p in prompts if p.pair is not None})
    extras = sum(p.pair is None for p in prompts)
    return (
        f"**{len(prompts)} prompts** · {n_pos} {esc(positive)} (+1) · {len(prompts) - n_pos} {esc(negative)} (−1) · "
        f"{pairs} pairs" + (f" · {extras} extra" if extras else "")
    )


def table(prompts: list[Prompt], states: list[str] | None = None) -> str:
    """The expanded prompts, at most MAX_ROWS of those from templates; the user's extra prompts (no pair) are
    always all shown, after them, so one just added is never cut off. `states` (K > 2): grouped by state, each
    prompt's state named instead of its polarity."""
    if states:
        return _table_k(prompts, states)
    templated = [p for p in prompts if p.pair is not None]
    extras = [p for p in prompts if p.pair is None]
    rows = ["| pair | polarity | prompt |", "| --- | --- | --- |"]
    for p in templated[:MAX_ROWS]:
        rows.append(f"| {p.pair} | {p.polarity:+d} | {esc(p.text)} |")
    if len(templated) > MAX_ROWS:
        rows.append(
            f"| | | … and {len(templated) - MAX_ROWS} more from the templates "
            "(`studio prompts PROJECT --task KIND` lists all) |"
        )
    for p in extras:
        rows.append(f"| – | {p.polarity:+d} | {esc(p.text)} (extra) |")
    return "\n".join(rows)


def _table_k(prompts: list[Prompt], states: list[str]) -> str:
    ordered = sorted(
        prompts, key=lambda p: (p.state, p.pair is None)
    )  # stable: template order within a state
    rows = ["| state | group | prompt |", "| --- | --- | --- |"]
    for p in ordered[:MAX_ROWS]:
        name = states[p.state] if p.state < len(states) else str(p.state)
        group = "–" if p.pair is None else str(p.pair)
        rows.append(f"| {esc(name)} | {group} | {esc(p.text)}{' (extra)' if p.pair is None else ''} |")
    if len(ordered) > MAX_ROWS:
        rows.append(
            f"| | | … and {len(ordered) - MAX_ROWS} more (`studio prompts PROJECT --task KIND` lists all) |"
        )
    return "\n".join(rows)


def error_block(error: str, saved_before: bool = True) -> str:
    """The TemplateError message in a code block, so the caret stays under the column it points at."""
    head = (
        "⚠ **Not saved — the last good templates are kept on disk.**"
        if saved_before
        else "⚠ **Not saved yet — this project has no templates of this kind so far.**"
    )
    return head + "\n\n```\n" + error.replace("```", "'''") + "\n```"


def no_templates(kind: str, positive: str, negative: str) -> str:
    """What an empty box means, and the next step (a new project made without a template set)."""
    example = (
        f"Is the door [{positive}, {negative}]?"
        if kind == "vqa"
        else f"a photo of a [{positive}, {negative}] door"
    )
    return (
        "**No templates yet.** Type one per line in the box above, e.g. "
        f"“{esc(example)}” — or start from one of the paper's sets (Project tab → New project → template)."
    )


#: The text of one kind's templates, merged from every tab's box (`text`, `version`: how many edits made it).
SharedText = SharedDoc


@dataclass
class Box:
    """One browser tab's template box: the values it sent that are not merged yet, in order; when it last typed."""

    handle: viser.GuiTextHandle
    typed_at: float = 0.0
    arrived: deque[str] = field(default_factory=deque)


@dataclass
class KindView:
    kind: str
    tab: viser.GuiTabHandle
    intro: viser.GuiMarkdownHandle
    status: viser.GuiMarkdownHandle
    preview: viser.GuiMarkdownHandle
    extra_text: viser.GuiTextHandle
    extra_polarity: viser.GuiDropdownHandle
    extra_add: viser.GuiButtonHandle
    extra_pick: viser.GuiDropdownHandle
    extra_remove: viser.GuiButtonHandle
    shared: SharedText
    #: The shared text changed by a value merged outside a box's callback (sync_boxes): the next call saves it.
    unsaved: bool = False


class PromptsPanel(Panel):
    def build(self) -> None:
        gui = self.gui
        gui.add_markdown(SYNTAX)
        tabs = gui.add_tab_group()
        self.views: dict[str, KindView] = {}
        # The model's kind first: viser opens a tab group on its first tab (it has no way to pick one later).
        first = self._model_kind() or "vqa"
        self.boxes: dict[tuple[int, str], Box] = {}
        for kind in sorted(("vqa", "itr"), key=lambda k: k != first):
            with tabs.add_tab(kind.upper()) as tab:
                intro = gui.add_markdown("")  # each browser tab's own text box goes just after it (connect)
                status = gui.add_markdown("")
                with gui.add_folder("Extra prompts", expand_by_default=False):
                    extra_text = gui.add_text("Prompt", "", hint="a single prompt, used as it is")
                    extra_pol = gui.add_dropdown("Polarity", ("+1", "-1"), initial_value="+1")
                    extra_add = gui.add_button("Add extra prompt")
                    extra_pick = gui.add_dropdown("Remove", ("(none)",), initial_value="(none)")
                    extra_remove = gui.add_button("Remove selected extra")
                preview = gui.add_markdown("")
            view = KindView(
                kind,
                tab,
                intro,
                status,
                preview,
                extra_text,
                extra_pol,
                extra_add,
                extra_pick,
                extra_remove,
                SharedDoc(),
            )
            self.views[kind] = view
            extra_add.on_click(lambda e, v=view: self._add_extra(e, v))
            extra_remove.on_click(lambda e, v=view: self._remove_extra(e, v))
        self.following = True  # a test that drives sync_boxes itself turns this off
        threading.Thread(target=self._follow, name="prompt-boxes", daemon=True).start()

    def _follow(self) -> None:
        """Show each box that is behind and still the merged text, every 0.1 s — on viser's event loop, the thread
        that writes a browser's keystroke into its box's value, so a push never lands between a keystroke's
        arrival and its callback (which would lose it)."""
        loop = self.app.server.get_event_loop()

        def tick() -> None:
            if not self.app.lock.acquire(blocking=False):
                return  # an edit holds the lock: the next tick
            try:
                self.sync_boxes()
            except Exception as err:  # a bug must not stop the boxes following
                print(f"prompt boxes: {type(err).__name__}: {err}")
            finally:
                self.app.lock.release()

        while True:
            time.sleep(0.1)
            if self.following and not loop.is_closed():
                loop.call_soon_threadsafe(tick)

    def sync_boxes(self, now: float | None = None) -> int:
        """Merge what the boxes sent that no callback has merged (a box confirming a push runs none), and push the
        merged text into every box behind it that has been still for IDLE_S; how many were pushed."""
        now = time.monotonic() if now is None else now
        pushed = 0
        with self.app.lock:
            for (_, kind), box in list(self.boxes.items()):
                view = self.views.get(kind)
                if view is None:
                    continue
                if box.arrived and self._merge_arrived(view, box):
                    view.unsaved = True  # a changed value: its callback is still to come (viser runs it after
                    continue  # the value is heard here), and saves
                rep = view.shared.replicas.get(id(box))
                if rep is None or rep.in_step or now - box.typed_at < IDLE_S:
                    continue
                if rep.awaiting and now - rep.pushed_at < RETRY_S:
                    continue
                box.handle.value = marked(view.shared.text, rep.text)
                view.shared.pushed(id(box), now)
                pushed += 1
        return pushed

    def _merge_arrived(self, view: KindView, box: Box) -> bool:
        """Merge the box's values in the order they came (under the lock); True when the shared text changed."""
        changed = False
        while box.arrived:
            if view.shared.receive(id(box), unmarked(box.arrived.popleft())):
                box.typed_at = time.monotonic()  # (a page confirming a push is not typing)
                changed = True
        return changed

    def connect(self, client: viser.ClientHandle) -> None:
        with self.app.lock:
            for kind, view in self.views.items():
                with view.tab:
                    handle = client.gui.add_text(
                        f"{kind.upper()} templates",
                        view.shared.text,
                        multiline=True,
                        order=view.intro.order + 0.5,
                    )
                box = Box(handle)
                self.boxes[(client.client_id, kind)] = box
                view.shared.join(id(box))
                self.app.hear_values(handle, lambda value, b=box: self._heard(b, value))
                handle.on_update(lambda e, k=kind: self._typed(e, k))

    @staticmethod
    def _heard(box: Box, value: object) -> None:
        """On viser's event loop, as each value arrives: queued in order, merged under the lock by `typed`."""
        box.arrived.append(str(value))

    def disconnect(self, client_id: int) -> None:
        with self.app.lock:
            for key in [k for k in self.boxes if k[0] == client_id]:
                box = self.boxes.pop(key)
                self.app.hear_values(box.handle, None)
                self.views[key[1]].shared.leave(id(box))

    def refresh(self) -> None:
        with self.app.lock:
            p = self.app.state.project
            if p is None:
                return
            for view in self.views.values():
                draft = self.app.state.drafts.get(view.kind)
                view.shared.reset(draft.text if draft else "\n".join(p.templates(view.kind)))
                view.unsaved = False
                for (_, kind), box in list(self.boxes.items()):
                    if kind == view.kind:
                        box.arrived.clear()  # typed on the text replaced
                        box.handle.value = view.shared.text
                        view.shared.join(id(box))
                self._show(view)

    def changed(self, what: str) -> None:
        if what in ("prompts", "states", "model"):
            for view in self.views.values():
                self._show(view)

    def _model_kind(self) -> str | None:
        from studio.app.model_panel import model_kind

        p = self.app.state.project
        return model_kind(p.model) if p is not None else None

    def _show(self, view: KindView) -> None:
        p = self.app.state.project
        if p is None:
            return
        in_use = self._model_kind() == view.kind
        view.intro.content = f"**{KIND_NAMES[view.kind]}**" + (
            f" — the project's model ({code(p.model)}) uses these."
            if in_use
            else " — not used by the project's model."
        )
        view.extra_polarity.options = (f"+1 {p.positive}", f"-1 {p.negative}")
        extras = p.extras(view.kind)
        view.extra_pick.options = [f"{i + 1}. {t} ({pol:+d})" for i, (t, pol) in enumerate(extras)] or [
            "(none)"
        ]
        prompts, draft = actions.preview(self.app.state, view.kind)
        if prompts is None and not p.templates(view.kind) and not draft.text.strip():
            view.status.content = no_templates(view.kind, p.positive, p.negative)
            view.preview.content = ""
            return
        if prompts is None:
            view.status.content = error_block(draft.error or "", saved_before=bool(p.templates(view.kind)))
            view.preview.content = ""
            return
        saved = " · <small>saved</small>" if draft.saved else " · <small>not saved yet</small>"
        k_states = p.states if p.more_states else None
        view.status.content = summary(prompts, p.positive, p.negative, k_states) + saved
        view.preview.content = table(prompts, k_states)

    # -- callbacks ----------------------------------------------------------------------------------------------
    def _typed(self, event, kind: str) -> None:
        if event.client is None:  # our own assignment
            return
        box = self.boxes.get((event.client.client_id, kind))
        if box is not None:
            self.typed(event.client, kind, box.handle.value, box)

    def typed(self, client: viser.ClientHandle | None, kind: str, text: str, box: Box | None = None) -> None:
        """A box changed: its edit merged into the kind's text (text_merge) under the lock; the merged text
        expanded without the lock (a large set takes a while), then saved — unless a later edit came meanwhile
        (its own call saves the newer text)."""
        view = self.views[kind]
        doc = view.shared
        with self.app.lock:
            if box is None:  # not from a box (a script, a test): the whole text, as typed over everything
                doc.join("server")
                doc.receive("server", text)
            # every value the box sent, in order (calls run out of order, and skip a value equal to the last)
            elif not self._merge_arrived(view, box) and not view.unsaved:
                return
            view.unsaved = False
            merged, version = doc.text, doc.version
        prepared = self.app.prepare(client, actions.prepare_templates, self.app.state, kind, merged)
        if prepared is None:
            return
        with self.app.lock:
            if doc.version != version:
                return  # merged again meanwhile: that later call saves the newer text
            if self.app.edit(client, None, actions.commit_templates, self.app.state, prepared) is None:
                return
            self._show(view)
            self.app.changed("prompts")

    def _add_extra(self, event, view: KindView) -> None:
        polarity = 1 if view.extra_polarity.value.startswith("+") else -1
        with self.app.lock:
            before = len(self.app.state.project.extras(view.kind)) if self.app.state.project else 0
            self.app.edit(
                event.client,
                "prompts",
                actions.add_extra,
                self.app.state,
                view.kind,
                view.extra_text.value,
                polarity,
            )
            if self.app.state.project and len(self.app.state.project.extras(view.kind)) > before:
                view.extra_text.value = ""

    def _remove_extra(self, event, view: KindView) -> None:
        choice = view.extra_pick.value
        if choice == "(none)":
            return
        number = choice.split(".", 1)[0]
        if not number.isdigit():
            return  # not one of the rows this dropdown lists
        index = int(number) - 1
        self.app.edit(event.client, "prompts", actions.remove_extra, self.app.state, view.kind, index)
