"""Reading a VQA model's answer text as yes, no, or invalid (the paper's rule: anything else is invalid)."""

from __future__ import annotations

import re
from typing import Literal

Parsed = Literal["yes", "no", "invalid"]

_YES = {"yes", "yeah", "yep", "yup"}
_NO = {"no", "nope"}
_WORD = re.compile(r"[a-z]+")


def parse_answer(text: str) -> Parsed:
    """yes/no from the first word ("Yes.", "yes it is", "No, it's closed"); invalid when the first word is
    neither ("this door is open", "open", "") or the answer says both ("yes and no", "yes no")."""
    words = _WORD.findall(text.lower())
    if not words:
        return "invalid"
    first = words[0]
    if first in _YES:
        verdict: Parsed = "yes"
    elif first in _NO:
        verdict = "no"
    else:
        return "invalid"
    rest = set(words[1:])
    if verdict == "yes" and rest & _NO:
        return "invalid"
    if verdict == "no" and rest & _YES:
        return "invalid"
    return verdict


def implied_state(parsed: Parsed, polarity: int) -> int:
    """+1 or −1: the state an answer to a question of this polarity stands for; 0 when invalid."""
    if parsed == "yes":
        return polarity
    if parsed == "no":
        return -polarity
    return 0


#: How a VQA score matrix is read: the paper's share of valid answers implying +1 ("answers"), or the mean
#: probability of the +1 state from P(yes) at the first decoded token ("p_yes": continuous, no invalid answers).
VQA_SCORES = ("answers", "p_yes")


def check_vqa_score(value: str) -> str:
    """The value if it names a known way to read VQA answers, else ValueError listing them."""
    if value not in VQA_SCORES:
        raise ValueError(f"vqa score must be one of {', '.join(VQA_SCORES)}, not {value!r}")
    return value


def implied_p(p_yes, polarity):
    """P(the state is +1) from P(yes) to a question of this polarity: p_yes for +1 questions, 1 − p_yes for −1."""
    import numpy as np

    p = np.asarray(p_yes, dtype=np.float64)
    return np.where(np.asarray(polarity) > 0, p, 1.0 - p)
