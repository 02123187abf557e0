"""Which model fits your robot: CPU milliseconds per `predict` (N_rand = 5 RGB-shifted copies of one 480×640
frame, image tower only, as the runtime runs an ITR recognizer) for each listed open_clip architecture, beside
the paper's ViT-B-32 in the same run.

Weights are random (`openclip-random:ARCH/TAG`: the real architecture and preprocessing, built once into the
cache and loaded through the checkpoint path; MobileCLIP re-parameterised as deployed), so the milliseconds are
real and the accuracy is not measured here. `python -m studio.bench.models [--reps N] [--only ARCH ...]`; the
first run builds the checkpoints (up to 1.8 GB each, PE-Core-B-16's).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

from studio.models.costs import BASELINE, COSTS, params_m


def _frame(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:480, 0:640]
    base = np.stack([x / 640, y / 480, (x + y) / 1120], axis=-1) * 200
    return np.clip(base + rng.normal(0, 20, (480, 640, 3)), 0, 255).astype(np.uint8)


def measure(spec: str, reps: int, n_rand: int = 5, device: str = "cpu") -> dict:
    """Load `spec`, wrap it in a one-prompt ITR recognizer, and time `predict` (one warm-up, then `reps`)."""
    from studio.models import create_scorer
    from studio.prompts import Prompt
    from studio.runtime import Recognizer
    from studio.tuning import freeze

    t0 = time.perf_counter()
    scorer = create_scorer(spec, device=device)
    load_s = time.perf_counter() - t0
    frame = _frame()
    dim = int(scorer.embed_images([frame.astype(np.float32) / 255.0]).shape[-1])
    direction = np.random.default_rng(1).normal(size=(1, dim))
    doc = freeze.build(
        kind="itr",
        prompts=[Prompt("a photo", 1, None)],
        weights=[1.0],
        states=("on", "off"),
        spec=spec,
        weights_sha256=scorer.weights_sha256,
        preprocess=scorer.preprocess_contract(),
        card=freeze.model_card(spec=spec, setting="all", random_weights=True),
        text_embeddings=direction / np.linalg.norm(direction),
        n_rand=n_rand,
    )
    recognizer = Recognizer.from_document(doc, scorer=scorer)
    recognizer.predict(_frame(1))  # warm-up: first-call allocations and kernel selection
    wall, cpu = [], []
    for i in range(reps):
        img = _frame(2 + i)
        t, c = time.perf_counter(), time.process_time()
        recognizer.predict(img)
        wall.append(1000 * (time.perf_counter() - t))
        cpu.append(1000 * (time.process_time() - c))
    return {
        "spec": spec,
        "ms": statistics.median(cpu),
        "wall_ms": statistics.median(wall),
        "load_s": load_s,
        "side": scorer.preprocess.height,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m studio.bench.models", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--reps", type=int, default=3, help="timed predictions per model (median; default 3)")
    parser.add_argument(
        "--only", nargs="+", metavar="ARCH", help="only these architectures (and the baseline)"
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (default 1: the CPU time is then the work itself, steady on a shared machine, where "
        "idle threads of a parallel op spin and count as CPU time)",
    )
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)

    archs = [a for a in COSTS if not args.only or a in args.only or a == BASELINE]
    unknown = sorted(set(args.only or ()) - set(COSTS))
    if unknown:
        parser.error(f"no listed architecture {', '.join(unknown)}; listed: {', '.join(COSTS)}")
    load = os.getloadavg()[0]
    rows = []
    # the baseline first and again last: how far the machine's state drifted during the run
    for arch in [BASELINE, *[a for a in archs if a != BASELINE], BASELINE]:
        c = COSTS[arch]
        print(f"  measuring {arch} …", file=sys.stderr, flush=True)
        rows.append({**measure(f"openclip-random:{arch}/{c.tag}", args.reps, device=args.device), "cost": c})
    first, last = rows[0], rows.pop()
    base = first["ms"]
    print(
        f"Which model fits your robot: CPU ms per predict (process CPU time, all threads; N_rand 5 copies of a "
        f"480×640 frame through the image tower; RANDOM weights of the real architecture), device {args.device}, "
        f"torch {torch.__version__} with {torch.get_num_threads()} threads, {os.cpu_count()} CPUs, load average "
        f"{load:.1f} at the start and {os.getloadavg()[0]:.1f} at the end, median of {args.reps}"
    )
    head = (
        f"{'architecture':<18} {'tag':<20} {'px':>4} {'image params':>12} {'all params':>10} "
        f"{'CPU ms':>8} {'wall ms':>8} {'× ViT-B-32':>10}"
    )
    print(head)
    print("-" * len(head))
    for r in sorted(rows, key=lambda r: r["ms"]):
        c = r["cost"]
        print(
            f"{c.arch:<18} {c.tag:<20} {r['side']:>4} {params_m(c.params_image):>12} {params_m(c.params_total):>10} "
            f"{r['ms']:>8.0f} {r['wall_ms']:>8.0f} {r['ms'] / base:>10.2f}"
            + ("  (baseline: the paper's CLIP)" if c.arch == BASELINE else "")
        )
    print(
        f"Baseline again at the end: {last['ms']:.0f} CPU ms, {last['wall_ms']:.0f} wall ms (at the start "
        f"{first['ms']:.0f} / {first['wall_ms']:.0f}); a large gap means the machine was busy and the ratios are rough."
    )
    print(
        "Image params count the tower a robot runs per copy; the text tower runs only at export. Wall ms on an idle "
        "machine is about CPU ms / threads when torch parallelises well. Accuracy is not measured here (no "
        "pretrained weights on this machine): see the models' own papers."
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
