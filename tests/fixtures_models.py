"""Fixtures for the model and score tests: the tiny models (loaded once a session) and counters of real calls."""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np
import pytest


@pytest.fixture(scope="session")
def tiny_itr(_private_cache):
    from studio.models import create_scorer

    return create_scorer("tiny:itr", device="cpu")


@pytest.fixture(scope="session")
def tiny_vqa(_private_cache):
    from studio.models import create_scorer

    return create_scorer("tiny:vqa", device="cpu")


class Counter:
    """How many calls a module got and how many rows (images, texts, pairs) went through it."""

    def __init__(self):
        self.calls = 0
        self.rows = 0

    def hook(self, module, args, kwargs):
        x = args[0] if args else next(v for v in kwargs.values() if hasattr(v, "shape"))
        self.calls += 1
        self.rows += int(x.shape[0])


@contextmanager
def counting(*modules):
    """Forward pre-hooks on the real modules; yields one Counter per module."""
    counters = [Counter() for _ in modules]
    handles = [
        m.register_forward_pre_hook(c.hook, with_kwargs=True) for m, c in zip(modules, counters, strict=True)
    ]
    try:
        yield counters
    finally:
        for h in handles:
            h.remove()


def random_images(n: int, seed: int = 0, size=(24, 32)) -> list[np.ndarray]:
    """uint8 RGB images, each a different flat colour plus texture, so models see different inputs."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        base = rng.integers(40, 215, size=(1, 1, 3))
        tex = rng.integers(-40, 40, size=(*size, 3))
        out.append(np.clip(base + tex, 0, 255).astype(np.uint8))
    return out
