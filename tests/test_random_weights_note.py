"""A random-weight model's card and export summary name its own family (issue 20 §8): an openclip-random:* export
said "tiny:* models", which sent a user looking for a tiny model they never chose."""

from __future__ import annotations

from studio.tuning import freeze


def test_the_note_names_the_models_own_family():
    tiny = freeze.model_card(spec="tiny:itr", setting="opt")
    assert tiny["random_weights"] and tiny["note"] == freeze.TINY_NOTE  # unchanged: the goldens carry it
    rand = freeze.model_card(spec="openclip-random:ViT-B-32", setting="opt")
    assert rand["random_weights"] and rand["note"].startswith("openclip-random:* models have random weights")
    assert "tiny" not in rand["note"]
    folder = freeze.model_card(spec="hf-vlm:/models/tiny-vlm", setting="opt", random_weights=True)
    assert folder["note"].startswith("model hf-vlm:/models/tiny-vlm has random weights")
