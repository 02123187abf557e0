import pytest

from studio.models.answers import implied_state, parse_answer


@pytest.mark.parametrize(
    "text, parsed",
    [
        ("Yes.", "yes"),
        ("yes", "yes"),
        ("YES", "yes"),
        ("yes it is", "yes"),
        ("  yes, the door is open ", "yes"),
        ("yeah", "yes"),
        ("no", "no"),
        ("No.", "no"),
        ("no, it is closed", "no"),
        ("nope", "no"),
        ("this door is open", "invalid"),
        ("open", "invalid"),
        ("", "invalid"),
        ("...", "invalid"),
        ("yesterday", "invalid"),
        ("noon", "invalid"),
        ("yes and no", "invalid"),
        ("no yes", "invalid"),
        ("maybe yes", "invalid"),
    ],
)
def test_parse_answer(text, parsed):
    assert parse_answer(text) == parsed


@pytest.mark.parametrize(
    "parsed, polarity, state",
    [("yes", 1, 1), ("no", 1, -1), ("yes", -1, -1), ("no", -1, 1), ("invalid", 1, 0), ("invalid", -1, 0)],
)
def test_implied_state(parsed, polarity, state):
    assert implied_state(parsed, polarity) == state
