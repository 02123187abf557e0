"""The studio in a real browser without a GPU (software WebGL, as on remote desktops and CI), with the simulated
robot's room and without it (`studio serve --no-robot`): what a person waits for.

Issue 31 measured, at load ≈ 5: 30 photos took 45.5 s to show beside the hidden room against 7.0 s without it; the
page was usable after 14–17 s against 7–9 s; a label key's median 0.77 s against 0.2–0.29 s. The room is now built
the first time the Robot tab is shown and not drawn where it is not seen (studio.app.layout), so the budgets are:
30 photos within 1.5× of `--no-robot`, the page usable within 1.2×, a label key's cursor move ≤ 0.3 s median.

Three rows: `--no-robot`; the robot on, its tab never opened; the robot on, after its tab was opened once (the room
built, then hidden on the Label tab). Per row: the page usable (load → the tabs answer), 30 photos shown (chosen in
the file picker → 30 tiles in the grid), a label key's cursor move (1 pressed → "image k+1 of 30" shown; median and
p95 of 20), and a tab switch's p95 (a click → the new tab's first widget shown); then the waits of issue 31 §5:
the Images tab shown after the keys (its grid drawn then), a grid refresh's p95 (the "Only" filter), a bulk label
of 10 selected tiles' p95, and Stop of a running GA (click → "Run stopped early"). The machine's load is printed
beside: every figure is a wall time in a shared browser and server.

`python -m studio.bench.browser [--keys 20]` (needs /usr/bin/chromium and playwright: `pip install -e .[test]`).
"""

from __future__ import annotations

import argparse
import os
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from studio.imageio import encode_png
from studio.project import create_project

CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--no-sandbox", "--headless", "--disable-gpu", "--no-first-run", "--disable-background-networking"]
READY = re.compile(r"State Studio at (http://\S+)")
REPO = Path(__file__).resolve().parents[2]
N_PHOTOS = 30
#: The keys go to the page, not a widget: a click "anywhere" may land on a button (and press it).
BLUR_JS = "() => document.activeElement && document.activeElement.blur()"
ROOM_JS = "() => Object.keys(window.__viserSceneTree?.getState() || {}).filter(n => n.startsWith('/robot_room')).length"


def _png(seed: int) -> bytes:
    rng = np.random.default_rng(seed)
    img = np.broadcast_to(rng.integers(0, 255, 3, dtype=np.uint8), (240, 320, 3)).copy()
    img[:120, :160] = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    return encode_png(img)


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(project: Path, robot: bool, env: dict[str, str]) -> tuple[subprocess.Popen, str]:
    cmd = [sys.executable, "-m", "studio", "serve", str(project), "--port", str(_port())]
    if not robot:
        cmd.append("--no-robot")
    proc = subprocess.Popen(
        cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    found: list[str] = []
    ready = threading.Event()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            m = READY.search(line)
            if m and not found:
                found.append(m.group(1))
                ready.set()
        ready.set()

    threading.Thread(target=pump, daemon=True).start()
    if not ready.wait(120) or not found:
        proc.kill()
        raise RuntimeError("studio serve did not start")
    return proc, found[0]


def _p95(values: list[float]) -> float:
    return float(np.percentile(values, 95)) if values else float("nan")


TILES_JS = "() => [...document.querySelectorAll('[data-studio-tile]')].filter((t) => t.offsetParent)"
#: Bulk edits and grid refreshes timed per row (Stop: one GA run stopped); odd, so the bulk labels end on
#: "closed" and D_opt holds both states for the GA.
WORK_REPEATS = 5


def _visible_tiles(page, text: str = "") -> int:
    return page.evaluate(f"() => ({TILES_JS})().filter((t) => t.innerText.includes({text!r})).length")


def _work_that_shows_itself(page) -> dict[str, float]:
    """Issue 31 §5's waits, each from the click to its answer on screen: the Images tab shown after the label keys
    (its grid redrawn then), a grid refresh (the "Only" filter), a bulk label of 10 selected tiles, and Stop of a
    running GA (scores computed first, not timed)."""
    t0 = time.perf_counter()
    page.get_by_role("tab", name="Images", exact=True).click()
    page.wait_for_function(f"() => ({TILES_JS})().length >= {N_PHOTOS}")
    tab_grid = time.perf_counter() - t0
    refreshes, bulks = [], []
    only = (
        page.locator("xpath=//label[normalize-space(.)='Only']/ancestor::*[.//input][1]//input")
        .filter(visible=True)
        .first
    )
    for _ in range(WORK_REPEATS):
        for option, want in (("unlabelled", f"< {N_PHOTOS}"), ("all", f">= {N_PHOTOS}")):
            only.click()
            t0 = time.perf_counter()
            page.get_by_role("option", name=option, exact=True).filter(visible=True).first.click()
            page.wait_for_function(f"() => ({TILES_JS})().length {want}")
            refreshes.append(time.perf_counter() - t0)
    tile = lambda i: page.locator(f'[data-studio-tile="photo{i:02d}.png"]').filter(visible=True).first  # noqa: E731
    tile(20).click(modifiers=["Control"])  # past the label keys' images: D_opt keeps both states for the GA
    tile(29).click(modifiers=["Shift"])
    page.get_by_text("10 selected").filter(visible=True).first.wait_for()
    for k in range(WORK_REPEATS):
        name = ("closed", "open")[k % 2]
        button = page.get_by_role("button", name=name, exact=True).filter(visible=True).first
        t0 = time.perf_counter()
        button.click()
        page.wait_for_function(
            f"() => ({TILES_JS})().filter((t) => /^photo2[0-9]\\.png$/.test(t.getAttribute('data-studio-tile')) && "
            f"t.innerText.includes({name + ' · '!r})).length >= 10"
        )
        bulks.append(time.perf_counter() - t0)
    page.get_by_role("tab", name="Scores", exact=True).click()
    page.get_by_role("button", name="Compute missing scores", exact=True).filter(visible=True).first.click()
    page.get_by_text("Scoring with tiny:itr: done").filter(visible=True).first.wait_for(timeout=300_000)
    page.get_by_role("tab", name="Tuning", exact=True).click()
    engine = (
        page.locator("xpath=//label[normalize-space(.)='Engine']/ancestor::*[.//input][1]//input")
        .filter(visible=True)
        .first
    )
    engine.click()
    page.get_by_role("option", name="deap", exact=True).filter(visible=True).first.click()
    page.get_by_role("button", name="Run the GA", exact=True).filter(visible=True).first.click()
    stop = (
        page.get_by_role("button", name="Stop (keep the best so far)", exact=True).filter(visible=True).first
    )
    page.wait_for_function(
        "() => [...document.querySelectorAll('button')].some((b) => b.textContent.includes('Stop (keep') && "
        "!b.disabled && b.offsetParent)"
    )
    t0 = time.perf_counter()
    stop.click()
    page.get_by_text("Run stopped early").filter(visible=True).first.wait_for()
    stop_s = time.perf_counter() - t0
    return {
        "grid_tab": tab_grid,
        "refresh_p95": _p95(refreshes),
        "bulk_p95": _p95(bulks),
        "stop": stop_s,
    }


def measure(browser, robot: bool, open_robot: bool, keys: int, work: Path) -> dict[str, float]:
    """One row: a fresh project and server, one page."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    root = work / f"p-{int(robot)}{int(open_robot)}"
    create_project(root, positive="open", negative="closed", template="room", model="tiny:itr")
    photos = work / "photos"
    photos.mkdir(exist_ok=True)
    files = []
    for i in range(N_PHOTOS):
        path = photos / f"photo{i:02d}.png"
        if not path.exists():
            path.write_bytes(_png(i))
        files.append(str(path))
    env = dict(os.environ, STUDIO_HOME=str(work / "home"), PYTHONUNBUFFERED="1", HF_HUB_OFFLINE="1")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    proc, url = _serve(root, robot, env)
    context = browser.new_context(viewport={"width": 1400, "height": 1000})
    context.set_default_timeout(180_000)
    try:
        page = context.new_page()
        t0 = time.perf_counter()
        page.goto(url)
        page.get_by_role("tab", name="Images", exact=True).click()
        page.get_by_role("button", name="Add an image or a .zip of images").wait_for()
        usable = time.perf_counter() - t0
        if open_robot:
            page.get_by_role("tab", name="Robot", exact=True).click()
            page.wait_for_function(f"() => ({ROOM_JS})() > 60", timeout=300_000)
            page.get_by_role("tab", name="Images", exact=True).click()
        button = (
            page.get_by_role("button", name="Add an image or a .zip of images").filter(visible=True).first
        )
        uuid = button.get_attribute("id")
        t0 = time.perf_counter()
        page.locator(f"#file_upload_{uuid}").set_input_files(files)
        page.wait_for_function(
            f"() => document.querySelectorAll('[data-studio-tile]').length >= {N_PHOTOS}", timeout=300_000
        )
        photos_s = time.perf_counter() - t0
        switches = []
        for name, shown in (
            ("Prompts", page.get_by_text("One template per line")),
            ("Model", page.get_by_role("button", name="Use this model for the project")),
            ("Label", page.get_by_text(f"image 1 of {N_PHOTOS}")),
        ):  # a click → the new tab's own widget shown
            t0 = time.perf_counter()
            page.get_by_role("tab", name=name, exact=True).click()
            shown.filter(visible=True).first.wait_for()
            switches.append(time.perf_counter() - t0)
        page.evaluate(BLUR_JS)
        moves, missed = [], 0
        for k in range(1, min(keys, N_PHOTOS - 1) + 1):
            t0 = time.perf_counter()
            page.keyboard.press("1")
            target = page.get_by_text(f"image {k + 1} of {N_PHOTOS}").filter(visible=True).first
            try:
                target.wait_for(timeout=30_000)
            except PlaywrightTimeout:  # counted, not timed: the row says how many keys never moved the cursor
                missed += 1
                page.screenshot(path=str(Path(tempfile.gettempdir()) / f"studio-bench-lost-key-{missed}.png"))
                page.evaluate(BLUR_JS)
                page.keyboard.press("ArrowRight")
                target.wait_for()
                continue
            moves.append(time.perf_counter() - t0)
        work_s = _work_that_shows_itself(page)
        return {
            "usable": usable,
            "photos": photos_s,
            "key_median": statistics.median(moves),
            "key_p95": _p95(moves),
            "switch_p95": _p95(switches),
            "missed": missed,
            **work_s,
        }
    finally:
        context.close()
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m studio.bench.browser", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--keys", type=int, default=20, help="label keys timed per row")
    parser.add_argument("--row", type=int, choices=(1, 2, 3), help="measure only this row (1: --no-robot)")
    args = parser.parse_args(argv)
    if not CHROMIUM.exists():
        print(f"browser bench: skipped ({CHROMIUM} is not installed)")
        return 0
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        print("browser bench: skipped (playwright is not installed: pip install -e .[test])")
        return 0
    os.environ.setdefault("MUJOCO_GL", "egl")
    rows = [
        ("--no-robot", False, False),
        ("robot, its tab never opened", True, False),
        ("robot, tab opened once", True, True),
    ]
    results = []
    print(
        f"The studio in chromium, software WebGL ({os.cpu_count()} cores, load {os.getloadavg()[0]:.1f} at start)"
    )
    print(
        f"{'':30} {'usable s':>9} {'30 photos s':>12} {'key median s':>13} {'key p95 s':>10} {'tab p95 s':>10} "
        f"{'keys lost':>9} {'grid tab s':>10} {'refresh p95':>11} {'bulk p95 s':>10} {'Stop s':>7}",
        flush=True,
    )
    with tempfile.TemporaryDirectory(prefix="studio-bench-browser-") as tmp, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        try:
            for name, robot, opened in rows if args.row is None else [rows[args.row - 1]]:
                r = measure(browser, robot, opened, args.keys, Path(tmp))
                results.append((name, r))
                print(
                    f"{name:30} {r['usable']:9.2f} {r['photos']:12.2f} {r['key_median']:13.3f} "
                    f"{r['key_p95']:10.3f} {r['switch_p95']:10.3f} {r['missed']:9d} {r['grid_tab']:10.3f} "
                    f"{r['refresh_p95']:11.3f} {r['bulk_p95']:10.3f} {r['stop']:7.3f}",
                    flush=True,
                )
        finally:
            browser.close()
    print(f"load {os.getloadavg()[0]:.1f} at the end")
    if len(results) < 2:
        return 0
    base = results[0][1]
    for name, r in results[1:]:
        print(
            f"{name}: photos {r['photos'] / base['photos']:.2f}× (budget 1.5×), usable "
            f"{r['usable'] / base['usable']:.2f}× (budget 1.2×), key median {r['key_median']:.3f} s (budget 0.3 s)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
