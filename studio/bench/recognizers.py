"""The recognizer every runtime bench times: ALL (equal weights) over a door template for a given scorer.

One function, so the benches that compare predict, watch, the ROS node and the light runtime time the same file.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

DOOR_TEMPLATE = "{, the photo of} {, a, the, this, that} [open, closed] door"


def all_door_document(
    scorer: Any,
    templates: Sequence[str] = (DOOR_TEMPLATE,),
    *,
    order: str | None = None,
    n_rand: int | None = None,
) -> tuple[dict[str, Any], int]:
    """(recognizer document, prompt count) for ALL over `templates`, scored by `scorer`'s own text tower."""
    from studio.prompts import expand
    from studio.tuning import freeze

    prompts = expand(list(templates))
    extra: dict[str, Any] = {} if n_rand is None else {"n_rand": n_rand}
    doc = freeze.build(
        kind="itr",
        prompts=prompts,
        weights=[1.0] * len(prompts),
        states=("open", "closed"),
        spec=scorer.spec,
        weights_sha256=scorer.weights_sha256,
        preprocess=scorer.preprocess_contract() if order is None else scorer.preprocess_contract(order),
        card=freeze.model_card(spec=scorer.spec, setting="all", project="bench"),
        text_embeddings=scorer.embed_texts([p.text for p in prompts]),
        **extra,
    )
    return doc, len(prompts)
