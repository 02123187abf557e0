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
        "--allow-host",
        action="append",
        default=[],
        metavar="NAME[:PORT]",
        help="a Host name (or name:port, e.g. an ssh tunnel's local end) the browser may use besides localhost; "
        "repeatable. Other names are refused (DNS rebinding)",
    )
    p.add_argument(
        "--data-root",
        action="append",
        default=[],
        metavar="FOLDER",
        help="a folder whose files a path typed in the app may point to (besides the open project, projects/ and "
        "the scratch project's home); repeatable",
    )
    p.add_argument(
        "--secret",
        action="store_true",
        help="ask for a per-launch secret even on 127.0.0.1 (on a machine shared with other users); beyond "
        "127.0.0.1 it is always asked for",
    )
    p.add_argument(
        "--no-robot",
        action="store_true",
        help="leave the simulated room out (its 3D view is heavy in a browser without a GPU)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from studio.app.server import serve
    from studio.app.viser_patches import GuardError, is_loopback, new_secret

    secret = new_secret() if args.secret or not is_loopback(args.host) else None
    if secret is not None and not is_loopback(args.host):
        print(
            f"note: binding {args.host}: only a browser that opened the URL below (with its secret) can use the "
            "studio; anyone who has that URL can edit the project",
            file=sys.stderr,
        )
        if args.host in ("0.0.0.0", "::") and not args.allow_host:
            print(
                "note: other machines must reach it under a name or address given with --allow-host "
                "(any other Host is refused)",
                file=sys.stderr,
            )

    def ready(url: str) -> None:
        print(f"State Studio at {url}  (Ctrl+C to stop)", flush=True)

    try:
        serve(
            args.project,
            host=args.host,
            port=args.port,
            robot=not args.no_robot,
            ready=ready,
            secret=secret,
            allow_hosts=args.allow_host,
            data_roots=args.data_root,
        )
    except GuardError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except ValueError as err:  # a malformed --allow-host
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
    return 0
