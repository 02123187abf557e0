import json
from collections import Counter

import pytest

from studio.project import paper_templates
from studio.prompts import Prompt, TemplateError, expand, expand_template, normalise

PAPER = paper_templates()


def test_cabinet_vqa_gives_80_questions_40_of_each_polarity():
    prompts = expand(PAPER["cabinet"]["vqa"])
    assert len(prompts) == 80
    assert Counter(p.polarity for p in prompts) == {1: 40, -1: 40}


def test_room_itr_gives_20_prompts():
    prompts = expand(PAPER["room"]["itr"])
    assert len(prompts) == 20
    assert Counter(p.polarity for p in prompts) == {1: 10, -1: 10}


def test_pairs_differ_only_in_the_state_slot():
    prompts = expand(PAPER["refrigerator"]["itr"])
    by_pair: dict[int, list[Prompt]] = {}
    for p in prompts:
        by_pair.setdefault(p.pair, []).append(p)
    assert len(by_pair) == 20
    for pair in by_pair.values():
        assert sorted(p.polarity for p in pair) == [-1, 1]
        pos = next(p for p in pair if p.polarity == 1).text
        neg = next(p for p in pair if p.polarity == -1).text
        assert pos.replace("open", "closed") == neg


def test_empty_alternative_drops_the_word_and_spaces_are_normalised():
    assert expand_template("Is {, a, the} door [open, closed] ?") == [
        ("Is door open?", "Is door closed?"),
        ("Is a door open?", "Is a door closed?"),
        ("Is the door open?", "Is the door closed?"),
    ]


def test_water_slot_with_an_empty_positive():
    texts = [(p.text, p.polarity) for p in expand(["Is water [, not] running in the sink ?"])]
    assert texts == [("Is water running in the sink?", 1), ("Is water not running in the sink?", -1)]


def test_nesting():
    prompts = expand(["{, the photo of} [open, closed] {{, glass, transparent} door, window}"])
    texts = [p.text for p in prompts if p.polarity == 1]
    assert texts == [
        "open door",
        "open glass door",
        "open transparent door",
        "open window",
        "the photo of open door",
        "the photo of open glass door",
        "the photo of open transparent door",
        "the photo of open window",
    ]


def test_order_is_stable_and_duplicates_removed():
    a = expand(["[open, closed] {door, door, gate}", "[open, closed] door"])
    assert [p.text for p in a] == ["open door", "closed door", "open gate", "closed gate"]
    assert [p.pair for p in a] == [0, 0, 1, 1]
    assert a == expand(["[open, closed] {door, door, gate}", "[open, closed] door"])


def test_extras_carry_their_polarity_and_no_pair():
    prompts = expand(["[open, closed] door"], extras=[("a fridge with light inside", 1)])
    assert prompts[-1] == Prompt("a fridge with light inside", 1, None)


def test_same_text_with_both_polarities_is_refused():
    with pytest.raises(TemplateError, match="both polarities"):
        expand(["[open, closed] door"], extras=[("open door", -1)])


@pytest.mark.parametrize(
    ("template", "message"),
    [
        ("Is {a, the door [open, closed]", r"unbalanced braces: '\{' at column 4 is never closed"),
        ("Is a} door [open, closed]", r"unbalanced braces: '\}' at column 5 closes nothing"),
        ("Is the door open?", "no state slot"),
        ("Is the [door, gate] [open, closed]", "2 state slots"),
        ("Is the door [open] ?", "needs exactly two"),
        ("{[open, closed]} door", "must be at the top level"),
    ],
)
def test_clear_errors(template, message):
    with pytest.raises(TemplateError, match=message):
        expand([template])


def test_error_points_at_the_column():
    with pytest.raises(TemplateError) as info:
        expand(["Is {a, the door [open, closed]"])
    lines = str(info.value).splitlines()
    assert lines[-1].index("^") - 2 == lines[-2].index("{") - 2


def test_empty_result_is_an_error():
    with pytest.raises(TemplateError, match="empty"):
        expand([])
    with pytest.raises(TemplateError, match="empty"):
        expand(["   ", ""])
    with pytest.raises(TemplateError, match="same text for both states"):
        expand(["{,}[, ]"])


def test_normalise():
    assert normalise("  Is   the door  open ? ") == "Is the door open?"


def test_every_paper_state_expands_with_balanced_polarities():
    for name, state in PAPER.items():
        for kind in ("vqa", "itr"):
            prompts = expand(state[kind])
            c = Counter(p.polarity for p in prompts)
            assert c[1] == c[-1] > 0, (name, kind)
    json.dumps([p.__dict__ for p in prompts])  # plain data: serialisable as is


def test_nesting_600_deep_is_a_template_error_not_a_recursion_error():
    from studio.prompts import MAX_NESTING

    deep = "{" * 600 + "a" + "}" * 600 + " [open, closed]"
    with pytest.raises(TemplateError, match="nest deeper than"):
        expand([deep])
    at_limit = "{" * (MAX_NESTING - 1) + "a" + "}" * (MAX_NESTING - 1) + " [open, closed]"
    assert len(expand([at_limit])) == 2  # the state slot is one level: MAX_NESTING levels in all


def test_nesting_600_deep_is_a_template_error_in_the_cli(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    from studio.project import create_project

    p = create_project(tmp_path / "p", positive="open", negative="closed", template="room")
    p.itr_templates = ["{" * 600 + "a" + "}" * 600 + " [open, closed]"]
    p.save()
    repo = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(repo)}
    out = subprocess.run(
        [sys.executable, "-m", "studio", "prompts", str(p.root), "--task", "itr"],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert out.returncode != 0 and "nest deeper than" in out.stderr, out.stderr[-2000:]
    assert "Traceback" not in out.stderr and "RecursionError" not in out.stderr


def test_byte_limits_on_the_set_and_on_what_it_expands_to():
    from studio.prompts import MAX_PROMPT_BYTES, MAX_TEMPLATE_BYTES, check_sizes, prompt_bytes

    slot = " [open, closed]"
    # Exactly at the set's byte limit is allowed; one byte over is not (the count, 2 prompts, is far below 5 000).
    at_limit = "a" * (MAX_TEMPLATE_BYTES - len(slot)) + slot
    assert len(at_limit.encode()) == MAX_TEMPLATE_BYTES
    check_sizes([at_limit])
    with pytest.raises(TemplateError, match=f"limit is {MAX_TEMPLATE_BYTES:,}"):
        expand(["a" + at_limit])
    # 1 000 prompts of 2.5 kB: under the count and the set limit, over the expanded limit.
    groups = "{a,b,c,d,e,f,g,h,i,j} {a,b,c,d,e,f,g,h,i,j} {a,b,c,d,e}"
    long = groups + " " + "x" * 2500 + slot
    assert 2 * 500 * 2500 < prompt_bytes([long]) and MAX_PROMPT_BYTES < prompt_bytes([long])
    with pytest.raises(TemplateError, match="bytes of prompts"):
        expand([long])
    with pytest.raises(TemplateError, match="bytes of prompts"):
        expand_template(long)
    # Worked by hand: "{a, bb} [open, closed]" makes at most 2 texts of 2 + 1 + 6 bytes, twice (both states).
    assert prompt_bytes(["{a, bb} [open, closed]"]) == 2 * 2 * (3 + 1 + 6)
