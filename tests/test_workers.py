"""The parallel suite's own rules: each xdist worker's ports and ROS 2 domains are its own, and the slow tests'
table names tests that exist."""

from __future__ import annotations

import ast
import socket
from pathlib import Path

import pytest

from tests import schedule, slow_tests, workers

TESTS = Path(__file__).resolve().parent


def _draw(monkeypatch, worker: str, n: int) -> tuple[set[int], set[int]]:
    monkeypatch.setenv("PYTEST_XDIST_WORKER", worker)
    monkeypatch.setenv("PYTEST_XDIST_WORKER_COUNT", "2")
    return {workers.free_port() for _ in range(n)}, {workers.ros_domain() for _ in range(n)}


def test_two_workers_never_hand_out_the_same_port_or_ros_domain(monkeypatch):
    ports0, domains0 = _draw(monkeypatch, "gw0", 50)
    ports1, domains1 = _draw(monkeypatch, "gw1", 50)
    assert not ports0 & ports1 and not domains0 & domains1
    assert len(ports0) == len(ports1) == 50  # a fresh one each call
    assert len(domains0) == len(domains1) == 50  # the worker's whole half of 1–100, each once
    assert all(p < 32768 for p in ports0 | ports1)  # below the ephemeral range every bind(0) lands in
    assert all(1 <= d <= 100 for d in domains0 | domains1)


def test_a_port_in_use_is_skipped(monkeypatch):
    monkeypatch.setenv("PYTEST_XDIST_WORKER", "gw3")
    held = []
    try:
        for _ in range(5):
            s = socket.socket()
            s.bind(("127.0.0.1", workers.free_port()))
            s.listen(1)
            held.append(s)
        taken = {s.getsockname()[1] for s in held}
        assert len(taken) == 5
        # the rotation comes round again after a full range: the held ones are never handed out
        drawn = {workers.free_port() for _ in range(workers.PORTS_PER_WORKER)}
        assert not drawn & taken
    finally:
        for s in held:
            s.close()


def _functions(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    return {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name.startswith("test_")}


@pytest.mark.parametrize("entry", sorted(slow_tests.SLOW))
def test_every_slow_entry_names_a_test_that_exists(entry):
    """A renamed or deleted test would leave its entry behind and `make test-fast` would quietly grow."""
    file, _, name = entry.partition("::")
    path = TESTS.parent / file
    assert path.is_file(), f"{entry}: no such test file"
    if name:
        assert name in _functions(path), f"{entry}: no such test function in {file}"


def test_a_slow_entry_marks_its_file_or_function_with_every_parameter(request):
    assert slow_tests.is_slow("tests/test_ros1.py::test_anything[a-b]")  # a whole file
    assert not slow_tests.is_slow("tests/test_ros1_other.py::test_anything")
    assert not slow_tests.is_slow("tests/test_workers.py::test_a_port_in_use_is_skipped")
    # what conftest.py did to this run's own items: every item of a listed file carries the marker
    for item in request.session.items:
        if slow_tests.is_slow(item.nodeid):
            assert item.get_closest_marker("slow") is not None, item.nodeid


def test_the_files_are_handed_out_longest_first_each_in_its_own_order():
    ids = ["t/a.py::x", "t/a.py::y", "t/b.py::x", "t/new.py::x", "t/c.py::x", "t/b.py::y", "t/new2.py::z"]
    seconds = {"t/a.py": 5.0, "t/b.py": 50.0, "t/c.py": 20.0}
    got = [ids[i] for i in schedule.order(ids, seconds)]
    # unknown files first (they may be long), in collection order; then b, c, a; a file's tests keep their order
    assert got == [
        "t/new.py::x",
        "t/new2.py::z",
        "t/b.py::x",
        "t/b.py::y",
        "t/c.py::x",
        "t/a.py::x",
        "t/a.py::y",
    ]
    assert schedule.order(ids, seconds) == schedule.order(list(ids), dict(seconds))  # every worker alike


def test_this_run_is_in_the_schedules_order_and_xdist_keeps_it(request):
    """What conftest.py did to this run: the collected files come longest first, and xdist's own reordering (the
    files with the most tests first) is off."""
    ids = [item.nodeid for item in request.session.items]
    assert [ids[i] for i in schedule.order(ids)] == ids
    if hasattr(request.config.option, "loadscopereorder"):
        assert request.config.option.loadscopereorder is False


@pytest.mark.parametrize("file", sorted(schedule.FILE_SECONDS))
def test_every_scheduled_file_exists(file):
    """A renamed file would be handed out as an unknown one (first): harmless, but the table should follow."""
    assert (TESTS.parent / file).is_file(), (
        f"{file}: no such test file (regenerate: python -m tests.schedule)"
    )
