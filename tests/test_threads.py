"""Work that the studio runs in threads (jobs, k-fold, the robot) gives what it gives when run alone."""

from __future__ import annotations

import threading

import numpy as np

from studio.bench.ga import planted_itr
from studio.runtime import scorers
from studio.tuning.ga import GASettings, optimise

# Long enough (a few tenths of a second each) that two unserialised runs interleave their draws from `random`.
SETTINGS = GASettings(population=40, generations=40)


def test_two_deap_runs_in_threads_equal_the_same_two_run_one_after_the_other():
    problem = planted_itr(n_opt=10, n_eval=2, n_pairs=10, seed=3).opt
    sequential = [optimise(problem, "deap", SETTINGS, seed=seed) for seed in (1, 2)]
    threaded: dict[int, object] = {}
    start = threading.Barrier(2)

    def work(seed: int) -> None:
        start.wait()
        threaded[seed] = optimise(problem, "deap", SETTINGS, seed=seed)

    threads = [threading.Thread(target=work, args=(seed,)) for seed in (1, 2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    for seed, alone in zip((1, 2), sequential, strict=True):
        together = threaded[seed]
        assert together.history == alone.history, f"seed {seed}: the threaded run drew other numbers"
        np.testing.assert_array_equal(together.best_weights, alone.best_weights)


def test_threads_loading_one_model_at_once_share_one_copy(monkeypatch):
    monkeypatch.setattr(scorers, "_SCORERS", {})  # nothing loaded yet in this process, as on a fresh robot
    start = threading.Barrier(4)
    got: list[object] = []

    def load() -> None:
        start.wait()
        got.append(scorers.shared_scorer("tiny:itr"))

    threads = [threading.Thread(target=load) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert len(got) == 4
    assert len({id(s) for s in got}) == 1, "each thread loaded its own copy of the model"
    assert scorers._SCORERS[("tiny:itr", None)] is got[0]


def test_a_model_that_takes_long_to_load_holds_up_no_other_model(monkeypatch):
    """A download of minutes in one job (the app's Score) must not stop another job loading another model."""
    import studio.models

    monkeypatch.setattr(scorers, "_SCORERS", {})
    monkeypatch.setattr(scorers, "_KEY_LOCKS", {})
    release, slow_started = threading.Event(), threading.Event()
    real = studio.models.create_scorer

    def create(spec, *, device=None):
        if spec == "slow:model":  # stands for weights still arriving over the network
            slow_started.set()
            assert release.wait(60)
            return object()
        return real(spec, device=device)

    monkeypatch.setattr(studio.models, "create_scorer", create)
    slow = threading.Thread(target=scorers.shared_scorer, args=("slow:model",))
    slow.start()
    assert slow_started.wait(60)
    try:
        fast: list[object] = []
        other = threading.Thread(target=lambda: fast.append(scorers.shared_scorer("tiny:itr")))
        other.start()
        other.join(120)
        assert fast and fast[0].kind == "itr", "the second model waited for the first one's load"
    finally:
        release.set()
        slow.join(60)
    assert ("slow:model", None) in scorers._SCORERS
