"""The --ray options shared by `studio score` and `studio table`: which batch map compute_scores gets."""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator
from typing import Any


def add_ray_args(p: argparse.ArgumentParser) -> None:
    # Defaults are None here and filled by studio.scoring.ray_pool (not imported until --ray is used).
    g = p.add_argument_group("Ray (the optional [scale] extra)")
    g.add_argument(
        "--ray", action="store_true", help="run the image copies' model calls on Ray (default: a local Ray)"
    )
    g.add_argument("--ray-address", metavar="ADDR", help="join this Ray cluster (implies --ray)")
    g.add_argument("--ray-actors", type=int, metavar="N", help="scorer actors, one model each (default 2)")
    g.add_argument(
        "--ray-cpus", type=float, metavar="C", help="CPUs per actor, fractions allowed (default 0.5)"
    )
    g.add_argument(
        "--ray-gpus", type=float, metavar="G", help="GPUs per actor, fractions allowed (default 0)"
    )


def _on(args: argparse.Namespace) -> bool:
    return bool(getattr(args, "ray", False) or getattr(args, "ray_address", None))


@contextlib.contextmanager
def batch_map(args: argparse.Namespace) -> Iterator[Any]:
    """local_map without --ray; else a RayScoring whose actors are stopped when the command ends."""
    from studio.scoring.scores import local_map

    if not _on(args):
        yield local_map
        return
    from studio.scoring.ray_pool import RayScoring

    given = {"actors": args.ray_actors, "cpus_per_actor": args.ray_cpus, "gpus_per_actor": args.ray_gpus}
    scoring = RayScoring(
        args.ray_address, device=args.device, **{k: v for k, v in given.items() if v is not None}
    )
    try:
        yield scoring
    finally:
        scoring.close()


def where(args: argparse.Namespace) -> str:
    """For the progress bar's label."""
    return " on Ray" if _on(args) else ""
