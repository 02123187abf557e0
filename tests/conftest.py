"""Shared fixtures. The real photos live in ../shared/datasets (never copied into the repo)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: ../shared/datasets beside the checkout; STUDIO_DATASETS overrides it for a checkout that lives elsewhere.
DATASETS = Path(os.environ.get("STUDIO_DATASETS") or REPO.parent / "shared" / "datasets")


# No test touches the network. Set at import, before any test module imports huggingface_hub (which reads these once).
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ["TRANSFORMERS_OFFLINE"] = "1"

# One math thread per test process: `make test` runs one xdist worker per CPU, so a worker's torch or BLAS pool of
# one thread per CPU only oversubscribes the machine, and an OpenMP pool whose threads wait for a busy CPU spins
# (tiny:vqa's golden frames: 0.3 s of CPU at one thread, 6.6 s at two, on the 2-CPU VM at load 12). Set before any
# test module imports torch or numpy, and inherited by the `studio` processes the tests start; a value already in
# the environment wins. The tests of the thread settings themselves set their counts explicitly.
for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


@pytest.fixture(autouse=True, scope="session")
def _private_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    """No test reads or fills the user's own caches."""
    os.environ.setdefault("STUDIO_CACHE", str(tmp_path_factory.mktemp("studio-cache")))


@pytest.fixture(scope="session")
def datasets_dir() -> Path:
    """../shared/datasets; a test that needs it skips when it is absent, but under CI its absence is a failure."""
    if not (DATASETS / "doordetect-states").is_dir():
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI=true but the real photos are missing: expected {DATASETS}/doordetect-states")
        pytest.skip(f"real photos not found at {DATASETS}/doordetect-states (../shared/datasets)")
    return DATASETS


def pytest_configure(config: pytest.Config) -> None:
    """xdist keeps the collection order below (tests/schedule.py) instead of its own, the files with the most tests
    first, which put the few-test, long browser files last and left a worker idle at the end."""
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The `slow` marker for the tests listed in tests/slow_tests.py and the `browser` marker for every test under
    tests/browser/ (`make test-fast` leaves both out: a browser file without its own `pytestmark` once ran 25 s of
    Chromium in the inner loop), and the files in the order the xdist workers should take them: the longest first
    (tests/schedule.py)."""
    from tests.schedule import order
    from tests.slow_tests import is_slow

    for item in items:
        if is_slow(item.nodeid):
            item.add_marker(pytest.mark.slow)
        if item.nodeid.startswith("tests/browser/"):
            item.add_marker(pytest.mark.browser)
    items[:] = [items[i] for i in order([item.nodeid for item in items])]


def _utf8(text: str) -> str:
    """The text with lone surrogates (a non-UTF-8 file name, escaped by the OS) written as \\udcXX escapes."""
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> object:
    """Under xdist a report travels to the controller as UTF-8: a report whose captured output or failure text
    holds a lone surrogate (the non-UTF-8 file name tests log such names) would crash the worker, and with it the
    whole run, so those characters are escaped in the report — the test's own checks ran before this."""
    outcome = yield
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return
    report = outcome.get_result()
    report.sections = [(_utf8(name), _utf8(content)) for name, content in report.sections]
    if report.longrepr is not None:
        text = str(report.longrepr)
        if _utf8(text) != text:
            report.longrepr = _utf8(text)
