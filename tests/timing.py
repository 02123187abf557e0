"""A pytest plugin that writes each test's outcome and time as it finishes (one JSON line per test phase), so the
slow tests can be found from a run that was cut short, and under xdist from every worker:

    STUDIO_TEST_TIMES=times.jsonl python -m pytest -p tests.timing -n 2 -m "not models"
    python -m tests.timing times.jsonl         # the slowest tests and files, and the total

Nothing is written unless STUDIO_TEST_TIMES names a file. Used to choose the `slow` entries in tests/slow_tests.py
(docs/benchmarks.md says how it was measured); it asserts nothing about speed.
"""

from __future__ import annotations

import json
import os
import resource
import sys
from collections import defaultdict

import pytest


def _cpu() -> float:
    """CPU seconds of this process and of its children that have been waited for."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item, nextitem):  # noqa: ANN001 - pytest's Item
    """Beside the phases' wall times, one "cpu" line per test (setup to teardown): a test whose wall time is far
    above its CPU is waiting, not working — what a second worker can fill."""
    path = os.environ.get("STUDIO_TEST_TIMES")
    start = _cpu() if path else 0.0
    result = yield
    if path:
        line = {"id": item.nodeid, "when": "cpu", "cpu_s": round(_cpu() - start, 3)}
        with open(path, "a", encoding="utf-8") as fh:
            fh.write(json.dumps(line) + "\n")
    return result


def pytest_runtest_logreport(report) -> None:  # noqa: ANN001 - pytest's TestReport
    path = os.environ.get("STUDIO_TEST_TIMES")
    if not path:
        return
    line = {
        "id": report.nodeid,
        "when": report.when,
        "outcome": report.outcome,
        "s": round(report.duration, 3),
        "worker": os.environ.get("PYTEST_XDIST_WORKER", ""),
    }
    with open(path, "a", encoding="utf-8") as fh:  # short appends: whole lines from several workers
        fh.write(json.dumps(line) + "\n")


def summary(path: str, top: int = 40) -> str:
    phases: dict[tuple[str, str], float] = {}
    outcome: dict[str, str] = {}
    cpu: dict[str, float] = {}
    with open(path, encoding="utf-8") as fh:
        for raw in fh:
            row = json.loads(raw)
            if row["when"] == "cpu":
                cpu[row["id"]] = row["cpu_s"]
                continue
            # under xdist a phase is reported by its worker and again by the controller: count it once
            phases[(row["id"], row["when"])] = row["s"]
            if row["outcome"] != "passed":
                outcome[row["id"]] = row["outcome"]
            else:
                outcome.setdefault(row["id"], "passed")
    per_test: dict[str, float] = defaultdict(float)
    for (nodeid, _), s in phases.items():
        per_test[nodeid] += s
    per_file: dict[str, float] = defaultdict(float)
    for nodeid, s in per_test.items():
        per_file[nodeid.split("::")[0]] += s
    per_file_cpu: dict[str, float] = defaultdict(float)
    for nodeid, c in cpu.items():
        per_file_cpu[nodeid.split("::")[0]] += c
    lines = [f"{len(per_test)} tests, {sum(per_test.values()):.0f} s of test time in all"]
    if cpu:
        lines[0] += f", {sum(cpu.values()):.0f} s of CPU (each worker and the children it waited for)"
    lines += ["", "slowest tests:"]
    lines += [
        f"{s:8.1f} s  {outcome.get(n, '?'):7} {n}"
        for n, s in sorted(per_test.items(), key=lambda x: -x[1])[:top]
    ]
    lines += ["", "slowest files:"]
    lines += [
        f"{s:8.1f} s  {per_file_cpu[n]:7.1f} s CPU  {n}" if cpu else f"{s:8.1f} s  {n}"
        for n, s in sorted(per_file.items(), key=lambda x: -x[1])[:top]
    ]
    bad = sorted(n for n, o in outcome.items() if o == "failed")
    lines += ["", f"failed ({len(bad)}):", *bad]
    return "\n".join(lines)


if __name__ == "__main__":
    print(summary(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 40))
