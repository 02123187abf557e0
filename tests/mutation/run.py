"""A hand-made mutation sample, runnable by anyone: each mutant is one text patch of the core (tests/mutation/
mutants.py); the runner applies it in a scratch copy of the checkout, runs the tests named for it, and reports the
mutant killed (a test failed) or survived (every test passed). The second fresh sample (`g-…`) is in
tests/mutation/mutants_g.py.

    python -m tests.mutation.run                 # every mutant, a table and the killed share
    python -m tests.mutation.run --only node-    # the mutants whose id starts with node-
    python -m tests.mutation.run --list          # what would run
    python -m tests.mutation.run --json out.json # the results as JSON too

The working tree is never touched: the copy is made once under a temporary folder and each file is restored
after its mutant. Before any mutant runs, the tests named in the selection run on the unmutated copy (a test
that fails there would "kill" every mutant); a patch whose text is no longer in its file is reported "stale" (the
code moved on: update the mutant), and is not counted; nor is a mutant whose tests ran past --timeout (no kill:
run it again, quieter). Equivalent mutants are not in the table (none is kept).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tests.mutation.mutants import MUTANTS as FIRST
from tests.mutation.mutants import Mutant
from tests.mutation.mutants_g import FRESH2

MUTANTS = FIRST + FRESH2

REPO = Path(__file__).resolve().parents[2]
COPIED = ("studio", "tests", "projects", "static", "ros", "docs", "README.md", "pyproject.toml", "setup.py")
IGNORED = shutil.ignore_patterns("__pycache__", "*.pyc", ".pytest_cache", "runs", "exports", ".lock", "demo")


def scratch_copy(into: Path) -> Path:
    for name in COPIED:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, into / name, ignore=IGNORED, symlinks=True)
        elif src.exists():
            shutil.copy2(src, into / name)
    return into


def run_tests(root: Path, tests: tuple[str, ...], timeout: float) -> tuple[int, float, str]:
    """(pytest's exit status, seconds, the output's tail); 124 when it ran past `timeout`."""
    env = dict(os.environ, PYTHONPATH=str(root), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    env.pop("PYTEST_XDIST_WORKER", None)
    cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", "-m", "not models", *tests]
    start = time.monotonic()
    try:
        done = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as err:
        out = (err.stdout or b"").decode() if isinstance(err.stdout, bytes) else (err.stdout or "")
        return 124, time.monotonic() - start, out[-2000:]
    return done.returncode, time.monotonic() - start, (done.stdout + done.stderr)[-2000:]


def files_of(tests: tuple[str, ...]) -> list[str]:
    """The test files (or node ids) of a selection, without its -k expression: the baseline runs them whole."""
    out, skip = [], False
    for arg in tests:
        if skip:
            skip = False
        elif arg == "-k":
            skip = True
        else:
            out.append(arg)
    return out


def apply(root: Path, m: Mutant) -> str | None:
    """Write the mutant into the copy; its original text, None when the patch no longer matches (stale)."""
    path = root / m.file
    text = path.read_text(encoding="utf-8")
    if text.count(m.old) != 1:
        return None
    path.write_text(text.replace(m.old, m.new), encoding="utf-8")
    return text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", default="", help="run the mutants whose id starts with this")
    ap.add_argument("--list", action="store_true", help="list the mutants and their tests, run nothing")
    ap.add_argument("--json", type=Path, help="also write the results here")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per mutant's test run")
    ap.add_argument("--no-baseline", action="store_true", help="skip the run on the unmutated copy")
    ap.add_argument(
        "--reverse",
        action="store_true",
        help="last mutant first (a second runner can meet the first half-way)",
    )
    args = ap.parse_args(argv)
    chosen = [m for m in MUTANTS if m.id.startswith(args.only)]
    if args.reverse:
        chosen.reverse()
    if args.list:
        for m in chosen:
            print(f"{m.id:32} {m.file}  →  {' '.join(m.tests)}")
        return 0
    results = []
    with tempfile.TemporaryDirectory(prefix="studio-mutation-") as tmp:
        root = scratch_copy(Path(tmp))
        if not args.no_baseline:
            tests = tuple(dict.fromkeys(f for m in chosen for f in files_of(m.tests)))
            rc, secs, out = run_tests(root, tests, args.timeout * 3)
            print(f"baseline: {len(tests)} test selections, rc {rc}, {secs:.0f} s", flush=True)
            if rc != 0:
                print(out, file=sys.stderr)
                print("the tests fail without any mutant: fix them first", file=sys.stderr)
                return 2
        for m in chosen:
            original = apply(root, m)
            if original is None:
                results.append({"id": m.id, "result": "stale", "seconds": 0.0})
                print(f"{m.id:32} STALE (the patch no longer matches {m.file})", flush=True)
                continue
            try:
                rc, secs, out = run_tests(root, m.tests, args.timeout)
            finally:
                (root / m.file).write_text(original, encoding="utf-8")
            # a run past the limit is no kill: the tests did not say the mutant is wrong (run it again, quieter)
            result = "timeout" if rc == 124 else "killed" if rc != 0 else "survived"
            results.append({"id": m.id, "result": result, "rc": rc, "seconds": round(secs, 1), "why": m.why})
            print(f"{m.id:32} {result.upper():9} rc {rc:3}  {secs:5.0f} s  {m.why}", flush=True)
            if result == "survived":
                print("    " + out.strip().splitlines()[-1] if out.strip() else "", flush=True)
    counted = [r for r in results if r["result"] not in ("stale", "timeout")]
    killed = sum(r["result"] == "killed" for r in counted)
    share = f"{killed / len(counted):.1%}" if counted else "n/a"
    timeouts = sum(r["result"] == "timeout" for r in results)
    stale = sum(r["result"] == "stale" for r in results)
    print(
        f"\n{killed} of {len(counted)} mutants killed ({share}); {timeouts} timed out, {stale} stale (not counted)"
    )
    if args.json:
        args.json.write_text(
            json.dumps({"killed": killed, "counted": len(counted), "results": results}, indent=1)
        )
    return 0 if killed == len(counted) else 1


if __name__ == "__main__":
    raise SystemExit(main())
