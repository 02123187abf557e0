"""Issue 23 §2: a score cache holds data, not code (real diskcache, the real tiny scorers).

A cache handed over with a project ("already scored") is untrusted: the studio's Disk stores arrays as .npy
(allow_pickle=False) and the rest as JSON; a pickle planted in it is refused unread, an older studio's pickled
cache is said once, emptied and scored again, and a planted row never makes the cache read or delete a file
outside it."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import diskcache
import numpy as np
import pytest

from studio.imageio import encode_png
from studio.prompts import Prompt
from studio.scoring.cache import FORMAT_KEY, CacheRefused, open_cache
from studio.scoring.scores import compute_scores
from tests import fixtures_models
from tests.fixtures_models import random_images

tiny_itr = fixtures_models.tiny_itr
tiny_vqa = fixtures_models.tiny_vqa

PROMPTS = [Prompt("an open door", 1, None), Prompt("Is the door open ?", 1, None)]


class _RunsCode:
    """Unpickling this writes a file: the proof that a cache read ran code."""

    def __init__(self, proof: Path) -> None:
        self.proof = proof

    def __reduce__(self):
        return (Path.write_text, (self.proof, "code ran"))


@pytest.fixture
def images(tmp_path) -> list[tuple[str, Path]]:
    out = []
    for i, rgb in enumerate(random_images(2, seed=3)):
        path = tmp_path / f"img{i}.png"
        path.write_bytes(encode_png(rgb))
        out.append((f"img{i}.png", path))
    return out


def _poison(cache: Path, proof: Path, *, keep_marker: bool) -> int:
    """Overwrite every entry of the cache with the code-running pickle, through diskcache's own (pickling) Disk;
    without `keep_marker` the studio's format key goes too (a cache as an older studio wrote it). Returns how many
    entries hold the pickle."""
    with diskcache.Cache(str(cache)) as plain:
        del plain[FORMAT_KEY]
        keys = list(plain.iterkeys())
        for key in keys:
            plain[key] = _RunsCode(proof)
        if keep_marker:
            plain[FORMAT_KEY] = b"JSON:" + b'"data-1"'  # the marker as DataDisk stores it
    return len(keys)


@pytest.mark.parametrize("scorer", ["tiny_itr", "tiny_vqa"])
def test_a_pickle_planted_in_a_studio_cache_is_refused_unread(scorer, images, tmp_path, request):
    scorer = request.getfixturevalue(scorer)
    cache, proof = tmp_path / "cache", tmp_path / "proof.txt"
    compute_scores(scorer, images, PROMPTS, cache, n_rand=2)
    assert _poison(cache, proof, keep_marker=True) > 0
    with pytest.raises(CacheRefused, match="not plain data"):
        compute_scores(scorer, images, PROMPTS, cache, n_rand=2)
    assert not proof.exists(), "reading the cache ran the planted code"


def test_an_older_pickled_cache_is_said_once_not_read_and_scored_again(tiny_itr, images, tmp_path, capsys):
    cache, proof = tmp_path / "cache", tmp_path / "proof.txt"
    fresh = compute_scores(tiny_itr, images, PROMPTS, tmp_path / "fresh", n_rand=2)
    compute_scores(tiny_itr, images, PROMPTS, cache, n_rand=2)
    n = _poison(cache, proof, keep_marker=False)  # no marker: a cache as an older studio wrote it
    capsys.readouterr()
    again = compute_scores(tiny_itr, images, PROMPTS, cache, n_rand=2)
    said = capsys.readouterr().err
    assert f"holds {n} entries an older studio stored as pickles" in said and "computed again" in said
    assert not proof.exists()
    assert np.array_equal(again.b, fresh.b)
    compute_scores(tiny_itr, images, PROMPTS, cache, n_rand=2)
    assert "pickles" not in capsys.readouterr().err, "said once"


def test_a_planted_row_naming_a_file_outside_the_cache_is_neither_read_nor_deleted(tmp_path):
    cache, victim = tmp_path / "cache", tmp_path / "victim.npy"
    np.save(victim, np.arange(3.0))
    with open_cache(cache) as store:
        store.set("itr-txt|m|a door", np.ones(4, np.float32))
    with sqlite3.connect(cache / "cache.db") as db:  # what a hand-made cache.db can say
        db.execute(
            "UPDATE Cache SET mode = 2, filename = ?, value = NULL WHERE key = ?",
            ("../victim.npy", "itr-txt|m|a door"),
        )
    with open_cache(cache) as store:
        with pytest.raises(CacheRefused):
            store["itr-txt|m|a door"]
        del store["itr-txt|m|a door"]
        store.clear()
    assert np.array_equal(np.load(victim), np.arange(3.0)), (
        "the file outside the cache was removed or changed"
    )


def test_the_cache_keeps_arrays_exactly_and_refuses_objects(tmp_path):
    with open_cache(tmp_path / "c") as store:
        big = np.random.default_rng(0).standard_normal((300, 40)).astype(np.float32)  # stored in a file
        store.set("a", big)
        store.set("b", ["yes", "yes", 0.75])
        store.set("c", "d1f0")
        assert np.array_equal(store["a"], big) and store["a"].dtype == np.float32
        assert store["b"] == ["yes", "yes", 0.75] and store["c"] == "d1f0"
        with pytest.raises(ValueError):
            store.set("d", np.array([object()], dtype=object))
        with pytest.raises(TypeError):
            store.set(("not", "a", "string"), 1)


def test_a_cache_opened_with_diskcaches_own_disk_is_refused(tiny_itr, images, tmp_path):
    with diskcache.Cache(str(tmp_path / "plain")) as plain:
        with pytest.raises(TypeError, match="open_cache"):
            compute_scores(tiny_itr, images, PROMPTS, plain, n_rand=2)
