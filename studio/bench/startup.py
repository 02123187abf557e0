"""How long the CLI takes to answer, each command in a fresh interpreter: `studio models` against `studio --help`
(the floor: Python, NumPy and the CLI's parser) and against the import of torch it no longer does.

`studio models` looks up weights on disk from a static table and imports no model library; the goal is that it
answers in under a second. `python -m studio.bench.startup`.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

GOAL_S = 1.0
REPO = Path(__file__).resolve().parents[2]


def _time(argv: list[str], reps: int) -> float:
    """Median wall seconds of `argv` in a fresh interpreter (start-up, imports and the answer, all included)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    times = []
    for _ in range(reps):
        started = time.perf_counter()
        subprocess.run(
            argv, env=env, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True
        )
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def measure(reps: int) -> list[tuple[str, float]]:
    py = sys.executable
    rows = [
        ("studio --help (the floor)", [py, "-m", "studio", "--help"]),
        ("studio models", [py, "-m", "studio", "models"]),
        ("import torch (what it no longer pays)", [py, "-c", "import torch"]),
    ]
    return [(name, _time(argv, reps)) for name, argv in rows]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m studio.bench.startup", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--reps", type=int, default=5, help="runs of each command (the median is shown)")
    args = parser.parse_args(argv)
    load = os.getloadavg()[0]
    rows = measure(args.reps)
    print(
        f"CLI start-up, each command in a fresh interpreter, median of {args.reps} runs "
        f"({os.cpu_count()} CPUs, load average {load:.1f} at the start)"
    )
    width = max(len(name) for name, _ in rows)
    print(f"{'command':<{width}}  wall s")
    print("-" * (width + 8))
    for name, seconds in rows:
        print(f"{name:<{width}}  {seconds:6.2f}")
    models = dict(rows)["studio models"]
    verdict = "met" if models < GOAL_S else f"MISSED ({models:.2f} s)"
    print(f"`studio models` answers in {models:.2f} s: the goal of < {GOAL_S:.0f} s is {verdict}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
