"""`studio watch`'s frames per second on a 640×480 video with tiny:itr, beside the bare predict cost in the same run.

The watch loop is everything a robot pays per frame: decoding the video (OpenCV), one RecognizerSet pass, the
trackers, and one JSON line. The bare row is `Recognizer.predict` on frames decoded beforehand, so the gap between
the two is the stream's own overhead. tiny:itr has random weights: only the costs mean anything, never a verdict.
`python -m studio.bench.watch`.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

W, H = 640, 480


def _frames(n: int) -> list[np.ndarray]:
    """Drawn frames with changing content (so every frame's copies are seeded afresh, as a camera's are)."""
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:H, 0:W]
    base = np.stack([x / W, y / H, (x + y) / (W + H)], axis=-1) * 200
    return [np.clip(base + rng.normal(0, 20, (H, W, 3)), 0, 255).astype(np.uint8) for _ in range(n)]


def _recognizer(folder: Path, n_rand: int, device: str):
    from studio import recognizer as rec
    from studio.bench.recognizers import all_door_document
    from studio.models import create_scorer

    scorer = create_scorer("tiny:itr", device=device)
    doc, _ = all_door_document(scorer, n_rand=n_rand)
    return scorer, rec.save(doc, folder / "bench-watch.json")


def measure(n: int, n_rand: int, device: str) -> dict[str, float]:
    import cv2

    from studio.runtime import Recognizer, RecognizerSet
    from studio.runtime.sources import open_source
    from studio.runtime.tracker import TrackedSet

    with tempfile.TemporaryDirectory() as tmp:
        scorer, path = _recognizer(Path(tmp), n_rand, device)
        video = Path(tmp) / "bench.avi"
        out = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (W, H))
        for f in _frames(n):
            out.write(np.ascontiguousarray(f[..., ::-1]))
        out.release()
        r = Recognizer.load(path, scorer=scorer)
        tracked = TrackedSet(RecognizerSet({"door": r}))
        for _, rgb in list(open_source(video))[:5]:  # warm-up: allocator, kernels, lazy imports
            r.predict(rgb)
            tracked.set.predict(rgb)
        # Paired per frame (the bare predict on the very frame watch just handled), medians: a shared machine's
        # load drifts, and pairing keeps the two rows comparable.
        decode, step_s, bare = [], [], []
        sink = io.StringIO()
        frames = iter(open_source(video))
        while True:
            t0 = time.perf_counter()
            item = next(frames, None)
            t1 = time.perf_counter()
            if item is None:
                break
            t, rgb = item
            step = tracked.update(t, rgb)
            sink.write(json.dumps(step.to_json(), separators=(",", ":")) + "\n")
            for ev in step.events:
                sink.write(json.dumps(ev.to_json()) + "\n")
            t2 = time.perf_counter()
            r.predict(rgb)
            t3 = time.perf_counter()
            decode.append(t1 - t0)
            step_s.append(t2 - t1)
            bare.append(t3 - t2)
        count = len(bare)
        med = lambda xs: 1000 * statistics.median(xs)  # noqa: E731
    return {
        "frames": count,
        "bare_ms": med(bare),
        "decode_ms": med(decode),
        "watch_ms": med([a + b for a, b in zip(decode, step_s, strict=True)]),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m studio.bench.watch", description=__doc__.splitlines()[0])
    full = os.environ.get("FULL", "") not in ("", "0")
    parser.add_argument("--frames", type=int, default=150 if full else 60, help="frames in the video")
    parser.add_argument("--n-rand", type=int, default=5, help="RGB-shifted copies per frame (the paper: 5)")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    import torch

    load = os.getloadavg()[0]
    m = measure(args.frames, args.n_rand, args.device)
    print(
        f"studio watch on a {W}×{H} MJPG video, tiny:itr (RANDOM weights: costs only), N_rand {args.n_rand}, "
        f"device {args.device}, torch {torch.__version__} with {torch.get_num_threads()} threads "
        f"({os.cpu_count()} CPUs, load average {load:.1f} at the start), median of {m['frames']} frames, paired"
    )
    head = f"{'':<38} {'ms/frame':>9} {'frames/s':>9}"
    print(head)
    print("-" * len(head))
    rows = [
        ("bare Recognizer.predict (baseline)", m["bare_ms"]),
        ("video decode alone (OpenCV)", m["decode_ms"]),
        ("watch: decode + predict + track + JSON", m["watch_ms"]),
    ]
    for name, ms in rows:
        print(f"{name:<38} {ms:>9.2f} {1000 / ms:>9.1f}")
    print(f"watch overhead beyond predict: {m['watch_ms'] - m['bare_ms']:.2f} ms per frame")
    return 0


if __name__ == "__main__":
    sys.exit(main())
