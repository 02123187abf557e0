"""Two people typing in one text box from two browser tabs, merged keystroke by keystroke (issue 31: typing in the
prompt box in two tabs at once, 10 keys gave 6 on disk).

A browser's box sends its whole text on each keystroke; `diff` turns the change since the text the server last had
from that box into operations (a deletion, an insertion), and `transform` moves them past the edits other tabs made
meanwhile — an operational transform over plain insert/delete operations (the Jupiter scheme: the server holds, per
box, the edits that box has not been shown yet). No keystroke is dropped: a concurrent insertion is never deleted
by the other tab's edit, and two insertions at one place are both kept (the earlier committed first).

`SharedDoc` is the server's text and `Replica` one box's view of it; `SharedDoc.receive` takes a box's new text and
returns the merged one. Plain functions and dataclasses: tested without viser (tests/test_text_merge.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field

#: Ends the text of a push, before the tag of the box's text it was made from (an invisible separator, U+2063).
PUSH_MARK = "\u2063"


def base_tag(text: str) -> str:
    """FNV-1a (32 bits) over the text's UTF-16 code units, as 8 hex digits: the page computes the same over its
    box's value (studio.app.viser_page), which is JavaScript's string."""
    data = text.encode("utf-16-le", "surrogatepass")
    h = 0x811C9DC5
    for i in range(0, len(data), 2):
        h = ((h ^ (data[i] | data[i + 1] << 8)) * 0x01000193) & 0xFFFFFFFF
    return f"{h:08x}"


def marked(text: str, base: str) -> str:
    """The value a push sets: `text`, for a box that still holds `base`."""
    return f"{text}{PUSH_MARK}{base_tag(base)}"


def unmarked(value: str) -> str:
    """A box's value without a push's tag (a page without the shim would send it back as it came)."""
    return value.split(PUSH_MARK, 1)[0]


@dataclass(frozen=True)
class Ins:
    pos: int
    text: str


@dataclass(frozen=True)
class Del:
    pos: int
    n: int


Op = Ins | Del


def apply(text: str, ops: list[Op]) -> str:
    for op in ops:
        if isinstance(op, Ins):
            text = text[: op.pos] + op.text + text[op.pos :]
        else:
            text = text[: op.pos] + text[op.pos + op.n :]
    return text


def diff(old: str, new: str) -> list[Op]:
    """The one contiguous change from `old` to `new` (common prefix and suffix kept): [Del, Ins], either empty."""
    if old == new:
        return []
    start = 0
    limit = min(len(old), len(new))
    while start < limit and old[start] == new[start]:
        start += 1
    end = 0
    while end < limit - start and old[len(old) - 1 - end] == new[len(new) - 1 - end]:
        end += 1
    ops: list[Op] = []
    if len(old) - end - start > 0:
        ops.append(Del(start, len(old) - end - start))
    if len(new) - end - start > 0:
        ops.append(Ins(start, new[start : len(new) - end]))
    return ops


def _xf1(a: Op, b: Op, a_first: bool) -> tuple[list[Op], list[Op]]:
    """a and b from one text: (a after b, b after a)."""
    if isinstance(a, Ins) and isinstance(b, Ins):
        if a.pos < b.pos or (a.pos == b.pos and a_first):
            return [a], [Ins(b.pos + len(a.text), b.text)]
        return [Ins(a.pos + len(b.text), a.text)], [b]
    if isinstance(a, Ins) and isinstance(b, Del):
        if a.pos <= b.pos:
            return [a], [Del(b.pos + len(a.text), b.n)]
        if a.pos >= b.pos + b.n:
            return [Ins(a.pos - b.n, a.text)], [b]
        before = a.pos - b.pos  # the insertion falls inside the deleted range: it is kept, the range split
        return [Ins(b.pos, a.text)], _dels([Del(b.pos, before), Del(b.pos + len(a.text), b.n - before)])
    if isinstance(a, Del) and isinstance(b, Ins):
        b2, a2 = _xf1(b, a, not a_first)
        return a2, b2
    assert isinstance(a, Del) and isinstance(b, Del)
    if a.pos + a.n <= b.pos:
        return [a], [Del(b.pos - a.n, b.n)]
    if b.pos + b.n <= a.pos:
        return [Del(a.pos - b.n, a.n)], [b]
    overlap = min(a.pos + a.n, b.pos + b.n) - max(a.pos, b.pos)
    start = min(a.pos, b.pos)
    return _dels([Del(start, a.n - overlap)]), _dels([Del(start, b.n - overlap)])


def _dels(ops: list[Del]) -> list[Op]:
    return [op for op in ops if op.n > 0]


def transform(a: list[Op], b: list[Op], a_first: bool = False) -> tuple[list[Op], list[Op]]:
    """Two edit sequences made on one text: (a to apply after b, b to apply after a); both orders give one text."""
    if not a or not b:
        return a, b
    if len(a) == 1 and len(b) == 1:
        return _xf1(a[0], b[0], a_first)
    if len(a) > 1:
        a1, b1 = transform(a[:1], b, a_first)
        a2, b2 = transform(a[1:], b1, a_first)
        return a1 + a2, b2
    a1, b1 = transform(a, b[:1], a_first)
    a2, b2 = transform(a1, b[1:], a_first)
    return a2, b1 + b2


@dataclass
class Basis:
    """A text a box may be typing on, and the edits that bring it to the shared text (`apply(text, behind)` is the
    shared text at every moment)."""

    text: str
    behind: list[Op] = field(default_factory=list)


@dataclass
class Replica:
    """One box as the server knows it. A box's message carries no version, and a push of the shared text reaches
    the box some time later, so the server keeps every text the box may be typing on: `bases[0]`, the box's own
    (its last message, or the last push it confirmed), then the pushes on their way to it, oldest first.

    The page confirms a push it shows by sending it back (studio.app.viser_page: a box no longer holding the text
    the push was made from keeps its own and sends that instead), so a message equal to a pending push moves the
    box onto it. A keystroke is read against the basis it is closest to — a keystroke is one character from the
    text it was typed on — the box's own on a tie; that also covers a confirmation lost to the page's 50 ms send
    throttle (issue 31: with one pushed text remembered, a
    second keystroke typed before the push landed was diffed against the pushed text and deleted the other tab's
    keys)."""

    bases: list[Basis]
    #: When the last push was made (time.monotonic), to wait for its confirmation before pushing again.
    pushed_at: float = -1e9

    @property
    def text(self) -> str:
        """The text the server last knew the box to hold."""
        return self.bases[0].text

    @property
    def behind(self) -> list[Op]:
        return self.bases[0].behind

    @property
    def in_step(self) -> bool:
        """The box holds the shared text (as far as the server has heard)."""
        return not self.bases[0].behind

    @property
    def awaiting(self) -> bool:
        """A push is on its way to the box, not confirmed yet."""
        return len(self.bases) > 1


#: More pushes than this in flight to one box at once is not a slow link but a gone one: the oldest is forgotten.
MAX_BASES = 16


@dataclass
class SharedDoc:
    text: str = ""
    version: int = 0
    replicas: dict[object, Replica] = field(default_factory=dict)

    def join(self, who: object) -> Replica:
        """A box that shows the shared text now."""
        rep = self.replicas[who] = Replica([Basis(self.text)])
        return rep

    def leave(self, who: object) -> None:
        self.replicas.pop(who, None)

    def reset(self, text: str) -> None:
        """The text replaced from outside (a project opened): every box is to show it."""
        self.text, self.version = text, self.version + 1
        for rep in self.replicas.values():
            rep.bases = [Basis(text)]

    def receive(self, who: object, new: str) -> bool:
        """Box `who` sent `new` (its whole text): its edit merged into the shared text. True when the shared text
        changed. Messages must be given in the order the box sent them."""
        rep = self.replicas.get(who) or self.join(who)
        for j in range(len(rep.bases) - 1, 0, -1):
            if rep.bases[j].text == new:  # the page confirms push j: the box shows it now
                del rep.bases[:j]
                return False
        sizes = [_size(diff(b.text, new)) for b in rep.bases]
        i = min(range(len(sizes)), key=lambda j: (sizes[j], j))
        del rep.bases[:i]  # the box has moved past the pushes before the one it typed on
        basis = rep.bases[0]
        ops = diff(basis.text, new)
        if not ops:
            return False
        mine, others = transform(ops, basis.behind)
        basis.text, basis.behind = new, others
        for later in rep.bases[1:]:  # pushes on their way to the box lack this keystroke
            later.behind = later.behind + mine
        self._commit(who, mine)
        return True

    def _commit(self, who: object, ops: list[Op]) -> None:
        if not ops:
            return
        self.text = apply(self.text, ops)
        self.version += 1
        for other, rep in self.replicas.items():
            if other != who:
                for basis in rep.bases:
                    basis.behind = basis.behind + ops

    def pushed(self, who: object, now: float = 0.0) -> None:
        """The server sent box `who` the shared text; the box shows it once the page confirms it."""
        rep = self.replicas.get(who)
        if rep is None:
            return
        if rep.bases[-1].text != self.text:  # (the same text pushed again is the same basis)
            rep.bases.append(Basis(self.text))
            if len(rep.bases) > MAX_BASES:
                del rep.bases[1]
        rep.pushed_at = now


def _size(ops: list[Op]) -> int:
    return sum(op.n if isinstance(op, Del) else len(op.text) for op in ops)
