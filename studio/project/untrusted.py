"""A project folder as data from someone else: where its symbolic links may lead, and names that are not UTF-8.

Projects travel as zips, git repositories and data sets. A link inside one to ~/.ssh or to private photos must not
be read, scored or shown in the gallery, so a link is followed only where it leads under the allowed folders; and
a file name that is not UTF-8 (a camera card, a cp437 unzip) is written with its bytes escaped wherever it is shown,
since one such name would otherwise close every browser tab's connection or end a command.
"""

from __future__ import annotations

import contextlib
import os
import stat
from collections.abc import Iterable, Sequence
from pathlib import Path

from studio.project.format import ProjectError


def link_roots(root: Path, projects_dir: Path, extra: Iterable[str | os.PathLike] = ()) -> list[Path]:
    """Where a symbolic link inside a project may lead (resolved): the project itself, the projects folder, each
    folder of $STUDIO_DATA_ROOTS (separated by os.pathsep) and `extra` (the app's `--data-root` folders). A project
    folder may come from someone else: a link in it to ~/.ssh or to private photos must not be read or shown."""
    env = [p for p in os.environ.get("STUDIO_DATA_ROOTS", "").split(os.pathsep) if p]
    return [Path(os.path.realpath(r)) for r in (root, projects_dir, *env, *extra)]


def outside(path: Path, roots: Sequence[Path]) -> Path | None:
    """Where `path` leads when that is outside every root (None when it is inside one)."""
    real = Path(os.path.realpath(path))
    return None if any(real == r or real.is_relative_to(r) for r in roots) else real


def link_refusal(project_root: Path, path: Path, real: Path, roots: Sequence[Path]) -> str:
    link = next((p for p in (path, *path.parents) if p.is_symlink()), path)
    shown = link.relative_to(project_root) if link.is_relative_to(project_root) else link
    return (
        f"{shown}: a symbolic link leading to {real}, outside the folders a project may link into "
        f"({', '.join(str(r) for r in roots)}); not read — allow the folder with `studio serve --data-root` or "
        "$STUDIO_DATA_ROOTS if it is yours"
    )


def check_file_link(root: Path, path: Path, roots: Sequence[Path]) -> None:
    """project.json or labels.json through a link out of the allowed folders: refused, unread. (A link to a
    device or FIFO is refused by _read_json as not a regular file.)"""
    with contextlib.suppress(OSError):
        if stat.S_ISREG(os.stat(path).st_mode):
            real = outside(path, roots)
            if real is not None:
                raise ProjectError(link_refusal(root, path, real, roots))


def printable(text: str) -> str:
    """`text` with the undecodable bytes of a file name (Python's surrogate escapes) written as \\xNN, so it can
    be sent to a browser or printed: one such name would otherwise close every tab's connection or end a command."""
    try:
        return text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
    except UnicodeEncodeError:  # a lone surrogate no file name decodes to (labels.json can spell one)
        return text.encode("utf-8", "backslashreplace").decode("utf-8")
