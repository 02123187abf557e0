"""The prompt template language of the paper's figure, and its expansion into prompts with polarity and pairs.

Syntax:
- ``{a, b, }`` alternatives, separated by commas; an empty alternative leaves the word out; braces nest.
- ``[positive, negative]`` the state slot: exactly one per template, at the top level, plain text inside
  (for the water VQA templates it is ``[, not]``).

Each choice of all the other slots gives one *pair*: the prompt with the positive alternative (polarity +1) and the
one with the negative alternative (polarity −1). ONE in ITR selects such a pair, so the pair id travels with the
prompt all the way into the recognizer JSON.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

POSITIVE, NEGATIVE = 1, -1
#: The most prompts a template set may expand to: braces multiply, so a 170-character template can ask for 10⁷
#: prompts (minutes and gigabytes). Counted before anything is expanded.
MAX_PROMPTS = 5000
#: The most bytes (UTF-8) a template set may hold, and its expanded prompts together: a set under the count can still
#: be 200 kB long and copy its bytes into every prompt. Both are checked before anything is expanded.
MAX_TEMPLATE_BYTES = 64_000
MAX_PROMPT_BYTES = 2_000_000
#: The deepest braces may nest: parsing and counting recurse once per level (Python stops at about 1 000 frames).
MAX_NESTING = 32


@dataclass(frozen=True)
class Prompt:
    text: str
    polarity: int  # +1: a "yes" / a match means the positive state; −1: the negative state
    pair: int | None = (
        None  # prompts from one choice of the non-state slots share a pair id; extras have none
    )


class TemplateError(ValueError):
    """A template that cannot be expanded; the message shows where."""


# --- parsing ---------------------------------------------------------------------------------------------------
# A template parses into a sequence of nodes: str (literal text), _Alt (alternatives, each a sequence) or
# _State (two plain-text alternatives).


@dataclass(frozen=True)
class _Alt:
    options: tuple[tuple, ...]


@dataclass(frozen=True)
class _State:
    positive: str
    negative: str


def _where(template: str, pos: int) -> str:
    return f"\n  {template}\n  {' ' * pos}^"


def _check_balance(template: str) -> None:
    """Report the first unmatched brace or bracket before parsing, so the error points at the real culprit."""
    stack: list[tuple[str, int]] = []
    for i, ch in enumerate(template):
        if ch in "{[":
            stack.append((ch, i))
            if len(stack) > MAX_NESTING:
                raise TemplateError(
                    f"braces nest deeper than {MAX_NESTING} levels at column {i + 1}: {template[:80]!r}"
                )
        elif ch in "}]":
            want = "{" if ch == "}" else "["
            if not stack or stack[-1][0] != want:
                kind = "braces" if ch == "}" else "brackets"
                raise TemplateError(
                    f"unbalanced {kind}: '{ch}' at column {i + 1} closes nothing" + _where(template, i)
                )
            stack.pop()
    if stack:
        ch, i = stack[-1]
        kind = "braces" if ch == "{" else "brackets"
        raise TemplateError(
            f"unbalanced {kind}: '{ch}' at column {i + 1} is never closed" + _where(template, i)
        )


def _parse(template: str) -> tuple:
    _check_balance(template)
    pos = 0

    def sequence(depth: int, closer: str | None) -> tuple[list, str | None]:
        """Parse until `closer` or a top-level comma inside a group; return (nodes, what stopped it)."""
        nonlocal pos
        nodes: list = []
        text: list[str] = []
        while pos < len(template):
            ch = template[pos]
            if ch == "{":
                if text:
                    nodes.append("".join(text))
                    text = []
                start = pos
                pos += 1
                options = []
                while True:
                    seq, stop = sequence(depth + 1, "}")
                    options.append(tuple(seq))
                    if stop == "}":
                        break
                    if stop is None:
                        raise TemplateError(
                            f"unbalanced braces: '{{' at column {start + 1} is never closed"
                            + _where(template, start)
                        )
                nodes.append(_Alt(tuple(options)))
            elif ch == "[":
                if depth > 0:
                    raise TemplateError(
                        f"the state slot '[...]' at column {pos + 1} is inside braces; it must be at the top level"
                        + _where(template, pos)
                    )
                if text:
                    nodes.append("".join(text))
                    text = []
                start = pos
                end = template.find("]", pos)
                if end < 0:
                    raise TemplateError(
                        f"unbalanced brackets: '[' at column {start + 1} is never closed"
                        + _where(template, start)
                    )
                inner = template[pos + 1 : end]
                if any(c in inner for c in "{}["):
                    raise TemplateError(
                        f"the state slot at column {start + 1} must hold plain text: '[positive, negative]'"
                        + _where(template, start)
                    )
                parts = inner.split(",")
                if len(parts) != 2:
                    raise TemplateError(
                        f"the state slot at column {start + 1} has {len(parts)} alternative(s); it needs exactly two,"
                        " '[positive, negative]'" + _where(template, start)
                    )
                pos_text, neg_text = (p.strip() for p in parts)
                if pos_text == neg_text:
                    raise TemplateError(
                        f"the state slot at column {start + 1} gives the same text for both states"
                        + _where(template, start)
                    )
                nodes.append(_State(pos_text, neg_text))
                pos = end + 1
                continue
            elif ch == "}" or ch == "]":
                if closer == ch:
                    pos += 1
                    if text:
                        nodes.append("".join(text))
                    return nodes, ch
                kind = "braces" if ch == "}" else "brackets"
                raise TemplateError(
                    f"unbalanced {kind}: '{ch}' at column {pos + 1} closes nothing" + _where(template, pos)
                )
            elif ch == "," and depth > 0:
                pos += 1
                if text:
                    nodes.append("".join(text))
                return nodes, ","
            else:
                text.append(ch)
                pos += 1
                continue
        if text:
            nodes.append("".join(text))
        return nodes, None

    nodes, stop = sequence(0, None)
    assert stop is None
    return tuple(nodes)


# --- expansion -------------------------------------------------------------------------------------------------

_SPACES = re.compile(r"\s+")
_SPACE_BEFORE_PUNCT = re.compile(r"\s+([?.,!;:])")


def normalise(text: str) -> str:
    """One space between words, none at the ends or before punctuation: "Is  door open ?" → "Is door open?"."""
    return _SPACE_BEFORE_PUNCT.sub(r"\1", _SPACES.sub(" ", text)).strip()


def _expand_seq(nodes: Iterable, state: str | None) -> list[str]:
    """All texts of a node sequence; `state` is the text put in the state slot."""
    choices: list[list[str]] = []
    for node in nodes:
        if isinstance(node, str):
            choices.append([node])
        elif isinstance(node, _Alt):
            # An alternative is a whole word group: strip its own padding so "{, a, the}" joins cleanly.
            choices.append([t.strip() for opt in node.options for t in _expand_seq(opt, state)])
        else:
            choices.append([state if state is not None else ""])
    return ["".join(parts) for parts in itertools.product(*choices)]


def _count_texts(nodes: Iterable) -> int:
    """How many texts `_expand_seq` would produce, without producing them (an upper bound: duplicates count)."""
    total = 1
    for node in nodes:
        if isinstance(node, _Alt):
            total *= sum(_count_texts(opt) for opt in node.options)
    return total


def _max_bytes(nodes: Iterable) -> int:
    """The longest text (UTF-8 bytes) `_expand_seq` could make of these nodes, without making any."""
    total = 0
    for node in nodes:
        if isinstance(node, str):
            total += len(node.encode())
        elif isinstance(node, _Alt):
            total += max((_max_bytes(opt) for opt in node.options), default=0)
        else:
            total += max(len(node.positive.encode()), len(node.negative.encode()))
    return total


def prompt_bytes(templates: Sequence[str]) -> int:
    """An upper bound on the bytes of the prompts `expand` would make from these templates, without expanding."""
    total = 0
    for template in templates:
        if template.strip():
            try:
                nodes = _parse(template)
            except TemplateError:
                continue  # expand reports it, with the template's number
            total += 2 * _count_texts(nodes) * _max_bytes(nodes)
    return total


def check_sizes(templates: Sequence[str], extras: Sequence[tuple[str, int]] = ()) -> None:
    """TemplateError when the set is over MAX_TEMPLATE_BYTES, MAX_PROMPTS or MAX_PROMPT_BYTES (nothing expanded)."""
    size = sum(len(t.encode()) for t in templates) + sum(len(str(text).encode()) for text, _ in extras)
    if size > MAX_TEMPLATE_BYTES:
        raise TemplateError(
            f"these templates hold {size:,} bytes; the limit is {MAX_TEMPLATE_BYTES:,} (split the set)"
        )
    total = count_prompts(templates) + len(extras)
    if total > MAX_PROMPTS:
        raise TemplateError(
            f"these templates would expand to {total:,} prompts; the limit is {MAX_PROMPTS:,} "
            "(each {a, b} group multiplies the count: remove alternatives or split the set)"
        )
    expanded = prompt_bytes(templates)
    if expanded > MAX_PROMPT_BYTES:
        raise TemplateError(
            f"these templates would expand to up to {expanded:,} bytes of prompts; the limit is "
            f"{MAX_PROMPT_BYTES:,} (long text inside {{a, b}} groups is copied into every prompt: shorten it)"
        )


def count_prompts(templates: Sequence[str]) -> int:
    """The number of prompts `expand` would make from these templates at most (two per pair), without expanding."""
    total = 0
    for template in templates:
        if template.strip():
            try:
                total += 2 * _count_texts(_parse(template))
            except TemplateError:
                continue  # expand reports it, with the template's number
    return total


def _count_states(nodes: Iterable) -> int:
    return sum(isinstance(n, _State) for n in nodes)


def expand_template(template: str) -> list[tuple[str, str]]:
    """The (positive prompt, negative prompt) pairs of one template, in order, normalised, duplicates removed."""
    nodes = _parse(template)
    n_states = _count_states(nodes)
    if n_states == 0:
        raise TemplateError(f"no state slot: write the two states as '[positive, negative]' in: {template!r}")
    if n_states > 1:
        raise TemplateError(
            f"{n_states} state slots; a template has exactly one '[positive, negative]': {template!r}"
        )
    state = next(n for n in nodes if isinstance(n, _State))
    count = 2 * _count_texts(nodes)
    if count > MAX_PROMPTS:
        raise TemplateError(
            f"the template would expand to {count:,} prompts; the limit is {MAX_PROMPTS:,}: {template[:80]!r}"
        )
    if count * _max_bytes(nodes) > MAX_PROMPT_BYTES or len(template.encode()) > MAX_TEMPLATE_BYTES:
        raise TemplateError(
            f"the template would expand to more than {MAX_PROMPT_BYTES:,} bytes of prompts: {template[:80]!r}"
        )
    pos = [normalise(t) for t in _expand_seq(nodes, state.positive)]
    neg = [normalise(t) for t in _expand_seq(nodes, state.negative)]
    pairs = list(dict.fromkeys(zip(pos, neg, strict=True)))
    pairs = [(p, n) for p, n in pairs if p or n]
    for p, n in pairs:
        if not p or not n:  # "[, closed]": the pair would hold one state's prompt only
            raise TemplateError(
                f"the template gives a prompt for the {'positive' if p else 'negative'} state only "
                f"({(p or n)!r} has no counterpart); each state needs its own text: {template!r}"
            )
    if not pairs:
        raise TemplateError(f"the template expands to nothing: {template!r}")
    return pairs


def expand(templates: Sequence[str], extras: Sequence[tuple[str, int]] = ()) -> list[Prompt]:
    """Every template's pairs, then the extra single prompts; stable order, each text once.

    A text that two templates both produce is kept where it first appears. The same text with both polarities is an
    error: it would vote for both states at once.
    """
    check_sizes(templates, extras)
    prompts: list[Prompt] = []
    polarity_of: dict[str, int] = {}

    def add(text: str, polarity: int, pair: int | None, origin: str) -> None:
        if not text:
            return
        seen = polarity_of.get(text)
        if seen is None:
            polarity_of[text] = polarity
            prompts.append(Prompt(text, polarity, pair))
        elif seen != polarity:
            raise TemplateError(f"the prompt {text!r} ({origin}) appears with both polarities")

    pair_id = 0
    for i, template in enumerate(templates):
        if not template.strip():
            continue
        try:
            pairs = expand_template(template)
        except TemplateError as err:
            raise TemplateError(f"template {i + 1}: {err}") from None
        for pos, neg in pairs:
            add(pos, POSITIVE, pair_id, f"template {i + 1}")
            add(neg, NEGATIVE, pair_id, f"template {i + 1}")
            pair_id += 1
    _singles_for_halves(prompts)
    for text, polarity in extras:
        if polarity not in (POSITIVE, NEGATIVE):
            raise TemplateError(f"extra prompt {text!r}: polarity must be +1 or -1, not {polarity!r}")
        add(normalise(text), polarity, None, "extra prompts")
    if not prompts:
        raise TemplateError(
            "the prompt list is empty: add at least one template with a '[positive, negative]' slot"
        )
    return prompts


def _singles_for_halves(prompts: list[Prompt]) -> None:
    """A pair that lost one half to an earlier duplicate (`[open, closed] door` then `[open, shut] door`) is no
    pair: its survivor becomes a single (pair None), so ONE can never pick a one-polarity "pair"."""
    members: dict[int, int] = {}
    for p in prompts:
        if p.pair is not None:
            members[p.pair] = members.get(p.pair, 0) + 1
    for k, p in enumerate(prompts):
        if p.pair is not None and members[p.pair] < 2:
            prompts[k] = Prompt(p.text, p.polarity, None)


def format_prompts(prompts: Sequence[Prompt]) -> str:
    """One line per prompt: polarity, pair id, text — what `studio prompts` prints."""
    lines = []
    for p in prompts:
        pair = "-" if p.pair is None else str(p.pair)
        lines.append(f"{p.polarity:+d}\t{pair}\t{p.text}")
    return "\n".join(lines)
