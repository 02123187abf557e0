"""`studio suggest`: which unlabelled images to label next (active labelling). Thin: studio.tuning.suggest does it."""

from __future__ import annotations

import argparse
import sys

from studio.cli.progress import ScoreBar
from studio.tuning.active import STRATEGIES


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "suggest",
        help="List the unlabelled images whose label would teach the tuning the most (active labelling).",
        description=(
            "Score the project's unlabelled images (from the cache where possible) and list the n the current "
            "weights are least sure of: the smallest margin from the decision threshold (margin), or where "
            "GA runs on k folds of the labels disagree (disagreement). The weights are the latest tuning run's "
            "OPT when its prompts are the current ones, else a quick GA on the D_opt labels, else ALL."
        ),
    )
    p.add_argument("project", help="project folder, or a name under projects/")
    p.add_argument("-n", type=int, default=10, help="how many images to list (default 10)")
    p.add_argument("--strategy", choices=STRATEGIES, default="margin", help="how to rank (default margin)")
    p.add_argument(
        "--model", metavar="SPEC", help="model spec (default: the project's model); see `studio models`"
    )
    p.add_argument("--cache", metavar="DIR", help="score cache folder (default: $STUDIO_CACHE/scores)")
    p.add_argument("--device", help="cpu, cuda, ... (default: the GPU when there is one)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from studio.models import RANDOM_WEIGHTS_NOTE, create_scorer
    from studio.project import load_project, printable
    from studio.tuning.suggest import suggest

    if args.n < 1:
        raise ValueError(f"-n must be at least 1, got {args.n}")
    project = load_project(args.project)
    for entry, why in project.problems:
        print(f"skipped {printable(entry.file)}: {why}", file=sys.stderr)
    spec = args.model or project.model
    scorer = create_scorer(spec, device=args.device)
    if scorer.random_weights:
        print(f"NOTE: {spec} has {RANDOM_WEIGHTS_NOTE}: the order below means nothing.")
    bar = ScoreBar(f"scoring {project.name} with {spec}", enabled=not args.no_progress)
    try:
        result = suggest(project, scorer, args.n, cache=args.cache, strategy=args.strategy, progress=bar)
    finally:
        bar.close()
    if not result.suggestions:
        print(f"project {project.name!r} has no unlabelled images: add some to get suggestions")
        return 0
    print(
        f"{len(result.suggestions)} of {result.n_pool} unlabelled images, most informative first "
        f"({args.strategy}; weights from {result.weights_from}):"
    )
    for i, s in enumerate(result.suggestions, 1):
        extra = f"  disagreement {s.disagreement:.2f}" if args.strategy == "disagreement" else ""
        print(f"{i:3d}. {s.image_id}  margin {s.margin:.4f}{extra}")
    print("label them in the app (Images tab → Label next) or in labels.json", file=sys.stderr)
    return 0
