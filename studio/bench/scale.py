"""Copies per second scored in process and through Ray with 1 and 2 actors, in one run (`make bench-scale`).

Every back end scores the same images into a fresh cache (so each also hashes them), after a warm-up forward in
process and after its actors are up (their start, which loads the model once per actor, is timed apart). On a 2-CPU machine Ray cannot win: the figure is its overhead (images
sent as bytes, decoded and hashed again on the worker, results sent back). On a cluster the copies/s grow with
the actors until the driver's cache writes or the network cap them. `tiny:itr` has random weights: only the
costs mean anything. Ray runs an actor on a fraction of a CPU with one torch thread (OMP_NUM_THREADS=1), so the
in-process path is timed with torch's default threads and with one: on a busy machine the default can be
several times slower (threads fighting over the cores). `python -m studio.bench.scale [--images N] [--model SPEC]`.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path


def _images(folder: Path, n: int, size: tuple[int, int]) -> list[tuple[str, Path]]:
    import numpy as np

    from studio.imageio import encode_png

    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        path = folder / f"frame{i:04d}.png"
        path.write_bytes(encode_png(rng.integers(0, 256, (*size, 3), dtype=np.uint8)))
        out.append((path.name, path))
    return out


def _run(scorer, images, prompts, cache: Path, batch_map) -> float:
    from studio.scoring.scores import compute_scores

    started = time.perf_counter()
    compute_scores(scorer, images, prompts, cache, batch_map=batch_map)
    return time.perf_counter() - started


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m studio.bench.scale", description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=48, help="images (each scored as 5 RGBShift copies)")
    ap.add_argument("--model", default="tiny:itr", help="model spec (default tiny:itr)")
    ap.add_argument("--cpus-per-actor", type=float, default=0.5)
    args = ap.parse_args(argv)
    try:
        from studio.scoring.ray_pool import RayScoring, connect
    except ImportError:
        print("bench-scale needs the [scale] extra (Ray): pip install 'state-studio[scale]'", file=sys.stderr)
        return 2
    os.environ.setdefault("STUDIO_CACHE", tempfile.mkdtemp(prefix="studio-bench-"))
    from studio.models import create_scorer
    from studio.prompts import Prompt
    from studio.scoring.scores import local_map

    scorer = create_scorer(args.model, device="cpu")
    prompts = [Prompt("an open door", 1, None), Prompt("a closed door", -1, None)]
    if scorer.kind == "vqa":
        prompts = [Prompt("Is the door open ?", 1, None)]
    tmp = Path(tempfile.mkdtemp(prefix="studio-bench-scale-"))
    images = _images(tmp, args.images, (240, 320))
    copies = 5 * len(images)
    print(
        f"{copies} copies ({len(images)} PNG images 320×240 × 5 RGBShift copies) of {args.model} on "
        f"{os.cpu_count()} CPUs ({platform.processor() or platform.machine()}, load average "
        f"{os.getloadavg()[0]:.1f}); fresh cache for each row"
    )
    _run(scorer, images[:4], prompts, tmp / "warm-up", local_map)  # the first forward's one-off costs
    import torch

    threads = torch.get_num_threads()
    rows = [
        (
            f"in process, {threads} thr",
            "-",
            "-",
            _run(scorer, images, prompts, tmp / "cache-local", local_map),
        )
    ]
    torch.set_num_threads(1)  # as Ray gives an actor on a fraction of a CPU (OMP_NUM_THREADS=1)
    rows.append(
        ("in process, 1 thr", "-", "-", _run(scorer, images, prompts, tmp / "cache-local1", local_map))
    )
    torch.set_num_threads(threads)
    started = time.perf_counter()
    connect()
    ray_start = time.perf_counter() - started
    for actors in (1, 2):
        with RayScoring(actors=actors, cpus_per_actor=args.cpus_per_actor, device="cpu") as scoring:
            started = time.perf_counter()
            scoring._pool(scorer)  # the actors' start (one model load each), apart from the copies
            pool_start = time.perf_counter() - started
            seconds = _run(scorer, images, prompts, tmp / f"cache-ray{actors}", scoring)
        rows.append((f"Ray, {actors} actor{'s' * (actors > 1)}", str(actors), f"{pool_start:.1f}", seconds))
    base = copies / rows[0][3]
    print(f"\n{'back end':<18} {'actors':>6} {'actor start s':>13} {'copies/s':>9} {'vs in process':>14}")
    for name, actors, pool_start, seconds in rows:
        rate = copies / seconds
        print(f"{name:<18} {actors:>6} {pool_start:>13} {rate:>9.1f} {rate / base:>13.2f}×")
    print(f"\nlocal Ray start (once per command): {ray_start:.1f} s")
    if scorer.random_weights:
        print(f"NOTE: {args.model} has random weights; only the costs above mean anything.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
