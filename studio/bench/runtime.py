"""The runtime's cost per prediction, from a decoded image array to the returned Prediction, split into the
model's forward and everything else (hashing, RGB-shift copies, preprocessing, the dot product, the decision).

Measured on `tiny:itr`: its weights are random, so only the overhead means anything here — the forward of a
real model is what it is; the goal is that the rest stays under 2 ms. `python -m studio.bench.runtime`.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

GOAL_MS = 2.0
SIZES = ((224, 224), (480, 640))  # a square crop, and a VGA robot camera frame
ITR_PROMPTS = ("{, the photo of} {, a, the, this, that} [open, closed] door",)  # the paper's room template


def _image(h: int, w: int, seed: int) -> np.ndarray:
    """A decoded-looking frame: gradients plus noise, uint8 RGB (the content changes per repetition)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w]
    base = np.stack([x / w, y / h, (x + y) / (w + h)], axis=-1) * 200
    return np.clip(base + rng.normal(0, 20, (h, w, 3)), 0, 255).astype(np.uint8)


class _ForwardTimer:
    """Wall time inside the vision tower's forward, via hooks on the real module (what 'model forward' means)."""

    def __init__(self, module):
        self.total = 0.0
        self.calls = 0
        self._start = 0.0
        module.register_forward_pre_hook(self._pre)
        module.register_forward_hook(self._post)

    def _pre(self, _module, _inputs):
        self._start = time.perf_counter()

    def _post(self, _module, _inputs, _output):
        self.total += time.perf_counter() - self._start
        self.calls += 1

    def take(self) -> float:
        t, self.total = self.total, 0.0
        return t


def _make_recognizer(folder: Path, n_rand: int, device: str):
    from studio import recognizer as rec
    from studio.bench.recognizers import all_door_document
    from studio.models import create_scorer

    scorer = create_scorer("tiny:itr", device=device)
    doc, n_prompts = all_door_document(scorer, list(ITR_PROMPTS), n_rand=n_rand)
    path = rec.save(doc, folder / f"bench-n{n_rand}.json")
    return scorer, path, n_prompts


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _ms(xs: list[float]) -> float:
    return 1000.0 * statistics.median(xs)


def measure(reps: int, n_rand: int, device: str) -> list[dict]:
    from studio import recognizer as rec
    from studio import runtime

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        scorer, path, n_prompts = _make_recognizer(Path(tmp), n_rand, device)
        r = runtime.Recognizer.load(path, scorer=scorer)
        timer = _ForwardTimer(scorer.model.visual)
        many = runtime.RecognizerSet(
            {f"r{i}": runtime.Recognizer.load(path, scorer=scorer) for i in range(10)}
        )
        # Warm up every size before measuring any: the first dozen calls pay for the allocator, oneDNN kernels
        # and lazy imports, and would otherwise be charged to whichever size happens to come first.
        for h, w in SIZES:
            for seed in range(10):
                r.predict(_image(h, w, 1000 + seed))
                many.predict(_image(h, w, 1000 + seed))
        for h, w in SIZES:
            frames = [_image(h, w, seed) for seed in range(reps + 3)]
            timer.take()
            total, fwd, copies, embed, decide, set_total = [], [], [], [], [], []
            for f in frames[3:]:
                t0 = time.perf_counter()
                r.predict(f)
                total.append(time.perf_counter() - t0)
                fwd.append(timer.take())
                # the same stages one by one, to say where the rest goes
                t0 = time.perf_counter()
                cp = runtime.copies_for([f], r.n_rand, r.max_shift)
                t1 = time.perf_counter()
                emb = runtime.embed_copies(scorer, cp, r.n_rand)
                t2 = time.perf_counter()
                r.decide(rec.itr_scores(emb, r.direction)[0])
                t3 = time.perf_counter()
                copies.append(t1 - t0)
                embed.append(t2 - t1 - timer.take())
                decide.append(t3 - t2)
                t0 = time.perf_counter()
                many.predict(f)
                set_total.append(time.perf_counter() - t0)
                timer.take()
            rows.append(
                {
                    "size": f"{w}×{h}",
                    "n_rand": n_rand,
                    "prompts": n_prompts,
                    "total": _ms(total),
                    "forward": _ms(fwd),
                    "rest": _ms([t - f for t, f in zip(total, fwd, strict=True)]),
                    "copies": _ms(copies),
                    "preprocess": _ms(embed),
                    "decide": _ms(decide),
                    "set10": _ms(set_total),
                }
            )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m studio.bench.runtime", description=__doc__.splitlines()[0]
    )
    full = os.environ.get("FULL", "") not in ("", "0")
    parser.add_argument(
        "--reps", type=int, default=60 if full else 20, help="timed predictions per image size"
    )
    parser.add_argument("--n-rand", type=int, default=5, help="RGB-shifted copies per image (the paper: 5)")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    import torch

    load = os.getloadavg()[0]
    rows = measure(args.reps, args.n_rand, args.device)
    print(
        f"Runtime predict cost on tiny:itr (RANDOM weights: only the overhead means anything), device {args.device}, "
        f"torch {torch.__version__} with {torch.get_num_threads()} threads, {_cpu()} ({os.cpu_count()} CPUs, "
        f"load average {load:.1f} at the start), median of {args.reps} predictions"
    )
    head = (
        f"{'image':>9} {'N_rand':>6} {'prompts':>7} {'total ms':>9} {'forward':>8} {'rest':>7} | "
        f"{'hash+copies':>11} {'preprocess':>10} {'dot+decide':>10} | {'10 recognizers':>14}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        print(
            f"{r['size']:>9} {r['n_rand']:>6} {r['prompts']:>7} {r['total']:>9.2f} {r['forward']:>8.2f} "
            f"{r['rest']:>7.2f} | {r['copies']:>11.2f} {r['preprocess']:>10.2f} {r['decide']:>10.3f} | "
            f"{r['set10']:>14.2f}"
        )
    worst = max(r["rest"] for r in rows)
    verdict = "met" if worst < GOAL_MS else "MISSED"
    print(
        f"runtime overhead beyond the model forward: {worst:.2f} ms at worst (goal < {GOAL_MS:g} ms: {verdict})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
