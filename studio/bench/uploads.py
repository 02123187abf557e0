"""What one uploaded image costs the server to commit, in a project of 10 and of 10 000 images (issue 24 §8).

A browser upload of many files arrives one file at a time; each is decoded and checked (prepare_upload, without the
app lock) and committed (commit_upload, under it). Committed in a batch (save=False, the app's upload batches),
a file is staged with its journal line and labels.json is written once at the batch's end, so the cost per file
should not depend on the project's size. Saved one by one, each file rewrites labels.json. The red team measured
≈ 0.3 s a file at 10 000 images before (a pure-Python JSON encoder and a pass over every image per file).
`python -m studio.bench.uploads`, no GUI: the app's own actions on an AppState.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

SIZES = (10, 10_000)


def _png(seed: int, value: int) -> bytes:
    from studio.imageio import encode_png

    rgb = np.full((8, 8, 3), value, np.uint8)
    rgb.reshape(-1)[:8] = np.frombuffer(seed.to_bytes(8, "little"), np.uint8)
    return encode_png(rgb)


def _project(root: Path, n: int) -> Path:
    """A project of n small distinct images, written directly (adding 10 000 through the app would be the bench)."""
    from studio.project import create_project

    create_project(root)
    images = root / "images"
    images.mkdir(exist_ok=True)
    entries = []
    for i in range(n):
        (images / f"x{i:06d}.png").write_bytes(_png(i, 0))
        entries.append({"file": f"x{i:06d}.png", "label": "positive" if i % 2 else None, "split": "opt"})
    (root / "labels.json").write_text(json.dumps({"version": 1, "images": entries}))
    return root


def per_file_ms(root: Path, files: int, *, batched: bool, first: int) -> tuple[float, float]:
    """Mean wall and CPU ms to prepare and commit one upload of `files` (after one upload that decodes the
    gallery once). CPU time leaves out the waits for fsync, which swing with the disk's other work."""
    from studio.app import actions, upload_actions
    from studio.app.state import AppState

    state = AppState()
    actions.open_project(state, root)
    upload_actions.upload(state, "warm-up.png", _png(first, 255))
    blobs = [(f"new{first + k}.png", _png(first + k + 1, 255)) for k in range(files)]
    started, cpu = time.perf_counter(), time.process_time()
    for name, data in blobs:
        report = upload_actions.commit_upload(
            state, upload_actions.prepare_upload(state, name, data), save=not batched
        )
        assert report.added, report
    if batched:
        upload_actions.save_uploads(state)
    return (time.perf_counter() - started) / files * 1000, (time.process_time() - cpu) / files * 1000


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m studio.bench.uploads", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--files", type=int, default=100, help="uploads timed per row (default 100)")
    parser.add_argument(
        "--sizes", default=",".join(map(str, SIZES)), help="project sizes, comma-separated (default 10,10000)"
    )
    args = parser.parse_args(argv)
    sizes = [int(n) for n in args.sizes.split(",")]
    load = os.getloadavg()[0]
    rows = []
    with tempfile.TemporaryDirectory(prefix="studio-bench-uploads-") as tmp:
        for n in sizes:  # a fresh project for each way, so both start from n images
            batched = per_file_ms(_project(Path(tmp) / f"b{n}", n), args.files, batched=True, first=10**6)
            each = per_file_ms(_project(Path(tmp) / f"e{n}", n), args.files, batched=False, first=10**6)
            rows.append((n, batched, each))
    print(
        f"Upload commit per file (prepare + commit, {args.files} small PNGs; {os.cpu_count()} CPUs, "
        f"load average {load:.1f} at the start)"
    )
    print(f"{'images in project':>17}  {'batched ms/file (CPU)':>22}  {'saved each ms/file (CPU)':>25}")
    print("-" * 68)
    for n, (bw, bc), (ew, ec) in rows:
        print(f"{n:>17,}  {bw:>13.2f} ({bc:>6.2f})  {ew:>16.2f} ({ec:>6.2f})")
    print("batched: labels.json written once per batch (the app's uploads); saved each: once per file")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
