"""Keystroke-level merging of one text box typed in from two browser tabs (studio.app.text_merge): every keystroke
of both is in the merged text, whatever order the server hears them in."""

from __future__ import annotations

import random

import pytest

from studio.app.text_merge import Del, Ins, SharedDoc, apply, diff, transform


def test_diff_finds_the_one_change():
    assert diff("abc", "abXc") == [Ins(2, "X")]
    assert diff("abc", "ac") == [Del(1, 1)]
    assert diff("abc", "aZc") == [Del(1, 1), Ins(1, "Z")]
    assert diff("same", "same") == []
    for old, new in (("", "xyz"), ("hello", ""), ("aaaa", "aaaaa"), ("abcabc", "abXcabc")):
        assert apply(old, diff(old, new)) == new


@pytest.mark.parametrize("seed", range(200))
def test_transform_converges_on_random_edits(seed):
    rng = random.Random(seed)
    text = "".join(rng.choice("ab \n") for _ in range(rng.randint(0, 12)))

    def edit(t: str) -> list:
        i = rng.randint(0, len(t))
        j = rng.randint(i, min(len(t), i + 3))
        return diff(t, t[:i] + "".join(rng.choice("XYZ") for _ in range(rng.randint(0, 3))) + t[j:])

    a, b = edit(text), edit(text)
    a2, b2 = transform(a, b)
    assert apply(apply(text, b), a2) == apply(apply(text, a), b2)


def test_two_boxes_typing_at_once_keep_every_key():
    doc = SharedDoc("Is the door [open, closed]?\nIs it [open, closed]?")
    start = doc.text
    doc.join("A"), doc.join("B")
    a_text, b_text = start, start
    line2 = start.index("\n") + 1
    # A types at the end of line 1, B at the start of line 2, interleaved, neither shown the other's keys
    for _ in range(10):
        a_text = a_text[: a_text.index("?")] + "a" + a_text[a_text.index("?") :]
        doc.receive("A", a_text)
        b_text = b_text[:line2] + "b" + b_text[line2:]
        doc.receive("B", b_text)
    assert doc.text == "Is the door [open, closed]aaaaaaaaaa?\nbbbbbbbbbbIs it [open, closed]?"
    for who in ("A", "B"):
        rep = doc.replicas[who]
        assert apply(rep.text, rep.behind) == doc.text  # each box knows what it lacks


def test_a_key_typed_while_the_merged_text_was_on_its_way_is_kept():
    doc = SharedDoc("abc")
    doc.join("A"), doc.join("B")
    doc.receive("B", "abcB")  # B typed; A has not been shown it
    doc.pushed("A")  # the server sends A the shared text "abcB", made on A's "abc"
    assert doc.replicas["A"].awaiting and not doc.replicas["A"].in_step
    doc.receive("A", "Xabc")  # but A typed X on "abc" before that arrived
    assert doc.text == "XabcB"
    rep = doc.replicas["A"]
    assert rep.text == "Xabc" and apply(rep.text, rep.behind) == doc.text
    doc.receive("A", "XabcY")  # its page keeps its own text (it changed since "abc") and types on
    assert doc.text == "XabcBY"


def test_a_push_the_page_sends_back_is_what_the_box_shows():
    doc = SharedDoc("abc")
    doc.join("A"), doc.join("B")
    doc.receive("B", "abcB")
    doc.pushed("A")
    assert not doc.receive("A", "abcB")  # the page showed the push and confirms it: nothing new typed
    rep = doc.replicas["A"]
    assert rep.in_step and not rep.awaiting and rep.text == "abcB"
    doc.receive("A", "abcBZ")
    assert doc.text == "abcBZ"


def test_same_place_insertions_are_both_kept_and_deletions_do_not_eat_them():
    doc = SharedDoc("ab")
    doc.join("A"), doc.join("B")
    doc.receive("A", "aXb")
    doc.receive("B", "aYb")
    assert sorted(doc.text) == sorted("aXYb") and len(doc.text) == 4
    doc = SharedDoc("abcdef")
    doc.join("A"), doc.join("B")
    doc.receive("A", "af")  # A deletes bcde
    doc.receive("B", "abcZdef")  # B typed Z inside it meanwhile
    assert doc.text == "aZf"


def _type_before_mark(text: str, line: int, key: str) -> str:
    """A person whose caret sits just before the "?" of their line types one key."""
    lines = text.split("\n")
    lines[line] = lines[line][:-1] + key + lines[line][-1]
    return "\n".join(lines)


def simulate_two_tabs(seed: int, keys: int = 12) -> tuple[SharedDoc, dict[str, str], list[str]]:
    """Two browser tabs typing at once over a slow link, as the studio's page and server talk (studio.app.viser_page,
    studio.app.prompts_panel): each keystroke sends the box's whole text, late, and the page's send throttle may let
    a later message replace one not sent yet; the server pushes the merged text into a box that lags and has been
    still (again if no confirmation came), naming the box's text it was made from, and the push lands late, between
    keystrokes typed meanwhile; a page still showing that text shows the push and sends it back, one typed in since
    keeps its text and sends that.
    Returns the server's document, each browser's final text and the lines every key should end in."""
    rng = random.Random(seed)
    start = ["Is the door [open, closed]?", "Is it [open, closed]?"]
    doc = SharedDoc("\n".join(start))
    who = ("A", "B")
    browser = {w: doc.text for w in who}  # what each box shows
    handle = {w: doc.text for w in who}  # the server's copy of each box's value (viser's handle.value)
    to_server: dict[str, list[str]] = {w: [] for w in who}
    to_browser: dict[str, list[tuple[str, str]]] = {w: [] for w in who}
    left = {w: keys for w in who}
    heard_at = {w: -100 for w in who}
    for w in who:
        doc.join(w)

    def send(w: str, text: str) -> None:
        if to_server[w] and rng.random() < 0.3:
            to_server[w][-1] = text  # the throttle sends only the newest of a burst
        else:
            to_server[w].append(text)

    def step(now: int, busy: bool) -> None:
        w = rng.choice(who)
        rep = doc.replicas[w]
        roll = rng.random()
        if busy and roll < 0.35 and left[w]:
            browser[w] = _type_before_mark(browser[w], who.index(w), w.lower())
            left[w] -= 1
            send(w, browser[w])
        elif roll < 0.6 and to_server[w]:
            handle[w] = to_server[w].pop(0)
            heard_at[w] = now
            doc.receive(w, handle[w])
        elif roll < 0.8 and to_browser[w]:
            pushed, base = to_browser[w].pop(0)
            if browser[w] == base:
                browser[w] = pushed
                send(w, pushed)
            else:  # typed in since the push was made: the page keeps its text and says so
                send(w, browser[w])
        elif not rep.in_step and now - heard_at[w] >= 2 and (not rep.awaiting or now - rep.pushed_at >= 6):
            if handle[w] != doc.text:  # viser sends a value only when it changes
                to_browser[w].append((doc.text, rep.text))
                handle[w] = doc.text
            doc.pushed(w, now)

    now = 0
    while any(left.values()):
        now += 1
        step(now, busy=True)
    for _ in range(3000):  # everyone stops typing: every message lands, the server pushes until all are level
        now += 1
        step(now, busy=False)
    return doc, browser, [start[0][:-1] + "a" * keys + "?", start[1][:-1] + "b" * keys + "?"]


@pytest.mark.parametrize("seed", range(300))
def test_two_tabs_over_a_slow_link_keep_every_key_and_end_level(seed):
    doc, browser, want = simulate_two_tabs(seed)
    assert doc.text.split("\n") == want
    assert browser == {"A": doc.text, "B": doc.text}
