"""`studio serve`: the studio in the browser."""

from __future__ import annotations

import argparse
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "serve",
        help="Start the studio in the browser (images, labels, prompts, model).",
        description="Start the studio web app on PROJECT (a folder, or a name under projects/). Without PROJECT it "
        "opens the scratch project in $STUDIO_HOME (default ~/.local/share/state-studio/untitled).",
    )
    p.add_argument(
        "project", nargs="?", help="project folder, or a name under projects/ (default: the scratch project)"
    )
    p.add_argument(
        "--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)"
    )
    p.add_argument("--port", type=int, default=8080, help="port (default 8080; the next free one if taken)")
    p.add_argument(
        "--no-robot",
        action="store_true",
        help="leave the simulated room out (its 3D view is heavy in a browser without a GPU)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from studio.app.server import serve

    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(
            f"warning: binding {args.host}: anyone who can reach this address can edit the project",
            file=sys.stderr,
        )

    def ready(url: str) -> None:
        print(f"State Studio at {url}  (Ctrl+C to stop)", flush=True)

    try:
        serve(args.project, host=args.host, port=args.port, robot=not args.no_robot, ready=ready)
    except KeyboardInterrupt:
        return 0
    return 0
