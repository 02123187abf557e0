"""How long a robot waits for its model at start-up: wall seconds of `studio.models.openclip_backend.load` from a
checkpoint file, open_clip's own path (random initialisation, then the checkpoint over it) against the fast path
(initialisation skipped, the same model bit for bit), in the same run.

Checkpoints are random weights of the real architectures (`openclip-random:`, built once into the cache), loaded
as `openclip-random:` loads them (the tag's preprocessing, MobileCLIP re-parameterised). One untimed load first
warms the file cache and the sha256 memo, then slow and fast alternate. `python -m studio.bench.load [--reps N]
[--only ARCH ...]`.
"""

from __future__ import annotations

import argparse
import gc
import os
import statistics
import sys
import time

from studio.models.costs import COSTS, params_m

DEFAULT_ARCHS = ("MobileCLIP2-S0", "ViT-B-32")


def _load(arch: str, skip_init: bool) -> float:
    from studio.models import openclip_backend, random_arch

    tag = COSTS[arch].tag
    path = random_arch.build(arch, tag)
    started = time.perf_counter()
    scorer = openclip_backend.load(
        f"openclip-random:{arch}/{tag}",
        arch,
        str(path),
        device="cpu",
        random_weights=True,
        preprocess_tag=tag,
        skip_init=skip_init,
    )
    seconds = time.perf_counter() - started
    del scorer
    gc.collect()
    return seconds


def measure(arch: str, reps: int) -> dict:
    """Median load seconds of each path; slow and fast alternate so that drift in the machine's load hits both."""
    _load(arch, True)  # untimed: the checkpoint into the page cache, its sha256 into the memo
    slow, fast = [], []
    for _ in range(reps):
        slow.append(_load(arch, False))
        fast.append(_load(arch, True))
    return {"arch": arch, "slow": statistics.median(slow), "fast": statistics.median(fast)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m studio.bench.load", description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=3, help="loads of each path per architecture (median)")
    parser.add_argument(
        "--only",
        nargs="+",
        metavar="ARCH",
        help=f"these listed architectures (default {' '.join(DEFAULT_ARCHS)})",
    )
    parser.add_argument(
        "--threads", type=int, default=1, help="torch threads (default 1, as studio.bench.models)"
    )
    args = parser.parse_args(argv)
    archs = args.only or list(DEFAULT_ARCHS)
    unknown = sorted(set(archs) - set(COSTS))
    if unknown:
        parser.error(f"no listed architecture {', '.join(unknown)}; listed: {', '.join(COSTS)}")
    import torch

    torch.set_num_threads(args.threads)
    load = os.getloadavg()[0]
    rows = []
    for arch in archs:
        print(f"  loading {arch} …", file=sys.stderr, flush=True)
        rows.append(measure(arch, args.reps))
    print(
        f"Model load at start-up: wall s of openclip_backend.load from a checkpoint file (RANDOM weights of the real "
        f"architecture), open_clip's own path vs the initialisation skipped, median of {args.reps}, torch "
        f"{torch.__version__} with {torch.get_num_threads()} threads, {os.cpu_count()} CPUs, load average "
        f"{load:.1f} at the start and {os.getloadavg()[0]:.1f} at the end"
    )
    head = f"{'architecture':<18} {'all params':>10} {'open_clip s':>11} {'fast s':>7} {'saved s':>8} {'× faster':>8}"
    print(head)
    print("-" * len(head))
    for r in rows:
        print(
            f"{r['arch']:<18} {params_m(COSTS[r['arch']].params_total):>10} {r['slow']:>11.2f} {r['fast']:>7.2f} "
            f"{r['slow'] - r['fast']:>8.2f} {r['slow'] / r['fast']:>8.1f}"
        )
    print(
        "Both paths give the same tensors bit for bit (tests/test_openclip_fastload.py); only the wait differs."
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
