"""The browser harness: a real `studio serve` subprocess on a free localhost port, driven by headless chromium.

Fixtures:
- `make_project(name, images=n, model=...)` — a temporary project with `n` small synthetic images (labelled
  alternately, all in D_opt).
- `start_server(project, robot=False, args=())` — starts `python -m studio serve PROJECT --port P --no-robot` and waits
  until it listens; every server started is stopped at teardown. `None` starts it on the scratch project (in a
  temporary $STUDIO_HOME). The robot's room is left out unless asked for: rendered in software by a GPU-less
  chromium it takes most of a 2-core machine.
- `browser` (session) — chromium from /usr/bin/chromium via Python playwright.
- `open_studio(server)` — a new page on the server, as a `StudioPage` with helpers for tabs, uploads, cards,
  notifications and screenshots (saved under test-artifacts/, which git ignores).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from studio.imageio import encode_png
from studio.project import Project, create_project
from tests.workers import free_port

REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / "test-artifacts"
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--headless",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
READY = re.compile(r"State Studio at (http://\S+)")
TIMEOUT_MS = 30_000  # generous: the machine is shared, and a passing test never waits this long
#: A screenshot is an artifact for people, never a check: one that cannot be taken in this long is skipped with a
#: warning (the landing CI of eb42cd5 failed on a screenshot that waited 30 s for the page's fonts on a loaded
#: machine, after every assertion before it had passed).
SHOT_TIMEOUT_MS = 10_000


def synthetic_png(seed: int, size: tuple[int, int] = (48, 64)) -> bytes:
    """A small image whose pixels differ per seed (so no two are the same picture)."""
    rng = np.random.default_rng(seed)
    h, w = size
    base = rng.integers(0, 255, 3, dtype=np.uint8)
    img = np.broadcast_to(base, (h, w, 3)).copy()
    img[: h // 2, : w // 2] = rng.integers(0, 255, (h // 2, w // 2, 3), dtype=np.uint8)
    return encode_png(img)


def wait_until(cond: Callable[[], object], timeout: float = 30.0, what: str = "condition") -> object:
    deadline = time.monotonic() + timeout
    while True:
        try:
            value = cond()
        except (OSError, ValueError):  # a file mid-replace, JSON not there yet
            value = None
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what} (last seen: {value!r})")
        time.sleep(0.1)


@dataclass
class StudioServer:
    proc: subprocess.Popen
    url: str
    project: Path | None
    log: list[str] = field(default_factory=list)

    def kill(self) -> None:
        """SIGKILL: no clean-up handler runs, as when the machine loses power or the OOM killer strikes."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait()  # a killed process always ends: no deadline (at load 30 it took over 10 s)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.kill()


@pytest.fixture(scope="session")
def studio_env(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """The servers' environment: their own home (scratch project), projects folder and cache, all temporary."""
    base = tmp_path_factory.mktemp("studio-env")
    env = dict(os.environ)
    env.update(
        STUDIO_HOME=str(base / "home"),
        STUDIO_PROJECTS=str(base / "projects"),
        STUDIO_CACHE=os.environ.get("STUDIO_CACHE", str(base / "cache")),
        HF_HUB_OFFLINE="1",
        TRANSFORMERS_OFFLINE="1",
        PYTHONUNBUFFERED="1",
    )
    (base / "projects").mkdir()
    return env


@pytest.fixture
def make_project(tmp_path: Path) -> Callable[..., Project]:
    def make(
        name: str = "proj", images: int = 0, model: str = "tiny:itr", template: str | None = "room"
    ) -> Project:
        project = create_project(
            tmp_path / name, positive="open", negative="closed", template=template, model=model
        )
        for i in range(images):
            project.add_image(synthetic_png(1000 + i), f"img{i}.png", 1 if i % 2 == 0 else -1, "opt")
        project.save()
        return project

    return make


@pytest.fixture
def start_server(studio_env: dict[str, str]) -> Iterator[Callable[..., StudioServer]]:
    started: list[StudioServer] = []

    def start(project: Path | None, robot: bool = False, args: tuple[str, ...] = ()) -> StudioServer:
        port = free_port()
        cmd = [sys.executable, "-m", "studio", "serve", "--port", str(port), *args] + (
            [] if robot else ["--no-robot"]
        )
        if project is not None:
            cmd.insert(4, str(project))
        proc = subprocess.Popen(
            cmd, cwd=REPO, env=studio_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        server = StudioServer(proc, "", project)
        started.append(server)
        found = threading.Event()

        def pump() -> None:
            assert proc.stdout is not None
            for line in proc.stdout:
                server.log.append(line.rstrip())
                m = READY.search(line)
                if m and not found.is_set():
                    server.url = m.group(1)
                    found.set()
            found.set()

        threading.Thread(target=pump, daemon=True).start()
        if not found.wait(60) or not server.url:
            server.kill()
            raise AssertionError("studio serve did not start:\n" + "\n".join(server.log))
        return server

    yield start
    for server in started:
        server.stop()
        print(f"--- studio serve log ({server.url}) ---\n" + "\n".join(server.log))  # shown when a test fails


@pytest.fixture(scope="session")
def browser():
    if not CHROMIUM.exists():
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI=true but {CHROMIUM} is missing (apt-get install -y chromium)")
        pytest.skip(f"{CHROMIUM} not installed (apt-get install -y chromium)")
    from playwright.sync_api import sync_playwright

    pw = sync_playwright().start()
    b = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
    yield b
    b.close()
    pw.stop()


def screenshot(page, path: Path) -> Path | None:
    """Save what the page shows, or warn and return None: a screenshot that cannot be taken (a renderer busy past
    SHOT_TIMEOUT_MS) says nothing about the studio, so it must not fail a test or hide the failure being recorded."""
    from playwright.sync_api import Error as PlaywrightError

    path.parent.mkdir(exist_ok=True)
    try:
        page.screenshot(path=str(path), timeout=SHOT_TIMEOUT_MS)
    except PlaywrightError as e:
        warnings.warn(f"screenshot {path.name} not taken: {str(e).splitlines()[0]}", stacklevel=2)
        return None
    return path


class StudioPage:
    """A browser tab on the studio, with the few moves the tests need."""

    def __init__(self, page, server: StudioServer, name: str) -> None:
        self.page = page
        self.server = server
        self.name = name
        self.shots = 0

    def tab(self, label: str) -> None:
        self.page.get_by_role("tab", name=label, exact=True).first.click()

    def upload(self, path: Path) -> None:
        """Through the page's own file input, as a user's file picker would."""
        self.tab("Images")
        button = self.page.get_by_role("button", name="Add an image or a .zip of images")
        button.wait_for()
        uuid = button.get_attribute("id")
        self.page.locator(f"#file_upload_{uuid}").set_input_files(str(path))

    def notification(self, text: str):
        """The notification holding `text`, once it is visible."""
        loc = self.page.locator(".mantine-Notification-root", has_text=text).first
        loc.wait_for(timeout=TIMEOUT_MS)
        return loc

    def close_notifications(self) -> None:
        for button in self.page.locator(".mantine-Notification-root button").all():
            try:
                button.click(timeout=1000)
            except Exception:  # one closing moves the others; a stale one is fine to miss
                pass

    def card(self, file: str):
        """The gallery card of one image (its folder, titled with the file name)."""
        xpath = (
            "xpath=//div[contains(@class,'mantine-Paper-root')]"
            f"[./div[contains(@class,'mantine-Paper-root')][normalize-space(text())='{file}']]"
        )
        loc = self.page.locator(xpath).first
        loc.wait_for(timeout=TIMEOUT_MS)
        return loc

    def visible(self, locator):
        """The first visible match: inactive tabs keep their elements in the page, hidden."""
        return locator.filter(visible=True).first

    def see(self, text: str, timeout: float = TIMEOUT_MS):
        """Wait until `text` is visible somewhere on the page; returns its locator."""
        loc = self.visible(self.page.get_by_text(text))
        loc.wait_for(timeout=timeout)
        return loc

    def field(self, label: str):
        """The input beside a viser label (viser's text boxes are not tied to their label by id)."""
        xpath = (
            f"xpath=//label[normalize-space(.)='{label}']/ancestor::*[.//textarea or .//input][1]"
            "//*[self::textarea or self::input]"
        )
        return self.visible(self.page.locator(xpath))

    def textbox(self, label: str):
        return self.field(label)

    def button(self, label: str):
        return self.visible(self.page.get_by_role("button", name=label, exact=True))

    def choose(self, label: str, option: str) -> None:
        """Pick an option of a viser dropdown (a Mantine Select: click it, then the option)."""
        self.field(label).click()
        self.visible(self.page.get_by_role("option", name=option, exact=True)).click()

    def click_in_card(self, file: str, button: str) -> None:
        self.card(file).get_by_role("button", name=button, exact=True).click()

    def shot(self, what: str) -> Path | None:
        self.shots += 1
        return screenshot(self.page, ARTIFACTS / f"{self.name}-{self.shots:02d}-{what}.png")


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):
    """Remember each phase's outcome on the test item, so fixtures can screenshot a failure."""
    report = yield
    setattr(item, f"rep_{report.when}", report)
    return report


@pytest.fixture
def open_studio(browser, request: pytest.FixtureRequest) -> Iterator[Callable[[StudioServer], StudioPage]]:
    contexts = []

    def open_(server: StudioServer, ready: str = "Images") -> StudioPage:
        """`ready`: the tab whose appearance says the page is built (a continuous project has no Images tab)."""
        context = browser.new_context(viewport={"width": 1400, "height": 1000})
        context.set_default_timeout(TIMEOUT_MS)
        contexts.append(context)
        page = context.new_page()
        page.goto(server.url)
        page.get_by_role("tab", name=ready, exact=True).wait_for(timeout=60_000)
        return StudioPage(page, server, f"{request.node.name}-{len(contexts)}")

    yield open_
    failed = getattr(request.node, "rep_call", None) is not None and request.node.rep_call.failed
    for i, context in enumerate(contexts):
        if failed:
            for page in context.pages:
                screenshot(page, ARTIFACTS / f"{request.node.name}-{i + 1}-FAILED.png")
        context.close()


@pytest.fixture
def scratch_dir(tmp_path: Path) -> Path:
    d = tmp_path / "files"
    d.mkdir()
    return d


@pytest.fixture
def helpers():
    """The plain helpers, for test modules (which do not import conftest)."""
    return type("Helpers", (), {"png": staticmethod(synthetic_png), "wait_until": staticmethod(wait_until)})
