"""What the app may show and read: escaping for viser's markdown, and the folders a typed path may point into.

viser renders markdown with raw HTML and does not sanitise it, so a file named `<img src=x onerror=alert(1)>.jpg`
would run script in every tab that shows it. Every file name, zip member name, state name, note and error text
that goes into markdown or HTML passes through `esc` (inline text) or `code` (a path or spec shown as code); text
we write ourselves needs neither. Both write a name's undecodable bytes as \\xNN (studio.project.printable): one
file name that is not UTF-8 would otherwise close every tab's connection.

A path typed in the app (open a folder, a new project's folder, the Robot tab's recognizer files) is read only
under the open project, the projects folder, the studio's home or a `--data-root` given to `studio serve`: the
person at the browser is not necessarily the one who started the server, and never gets to read any file the
server process can.
"""

from __future__ import annotations

import html
import os
import re
from collections.abc import Iterable
from pathlib import Path

from studio.project import ProjectError, printable

#: Markdown's punctuation that could make a link, split a table cell or open a code span (emphasis is harmless).
_MD_SPECIAL = re.compile(r"([\\`\[\]|])")
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


def esc(value: object) -> str:
    """`value` as plain text inside markdown (and HTML): no tag, entity, link, emphasis or line break survives."""
    text = _CONTROL.sub(" ", printable(str(value)))
    text = _MD_SPECIAL.sub(r"\\\1", text)
    return html.escape(text, quote=False)  # markdown text never lands in an attribute: quotes stay readable


def code(value: object) -> str:
    """`value` shown as code: an HTML <code> element, since markdown's own code span cannot escape a backtick."""
    text = html.escape(_CONTROL.sub(" ", printable(str(value))), quote=True).replace(
        "|", "&#124;"
    )  # | splits a table cell
    return f"<code>{text}</code>"


def allowed_roots(project_root: Path | None, data_roots: Iterable[Path]) -> list[Path]:
    """The folders a typed path may point into (resolved)."""
    from studio.app.home import studio_home
    from studio.project import repo_projects_dir

    roots = [repo_projects_dir(), studio_home(), *data_roots]
    if project_root is not None:
        roots.append(project_root)
    return [Path(os.path.realpath(r)) for r in roots]


#: The longest path and file name the system takes (Linux: PATH_MAX, NAME_MAX): a longer one is a user's error,
#: not an OSError from deep inside.
MAX_PATH_BYTES = 4096
MAX_NAME_BYTES = 255


def check_path(path: str | os.PathLike, roots: Iterable[Path], what: str) -> Path:
    """`path` (resolved, symlinks followed) when it lies under one of `roots`; ProjectError otherwise."""
    text = os.fsencode(path)
    if len(text) > MAX_PATH_BYTES or any(len(part) > MAX_NAME_BYTES for part in text.split(b"/")):
        raise ProjectError(
            f"{what} {os.fsdecode(text[:60])}… is too long ({len(text):,} bytes; a name may have "
            f"{MAX_NAME_BYTES}, a path {MAX_PATH_BYTES})"
        )
    if b"\x00" in text:
        raise ProjectError(f"{what} {os.fsdecode(text[:60])!r} holds a NUL character")
    resolved = Path(os.path.realpath(Path(path).expanduser()))
    roots = list(roots)
    if any(resolved == r or resolved.is_relative_to(r) for r in roots):
        return resolved
    where = ", ".join(str(r) for r in roots)
    raise ProjectError(
        f"{what} {path} is outside the folders this server reads ({where}); "
        "start `studio serve --data-root FOLDER` to allow another one"
    )


def _spec_paths(spec: str) -> list[str]:
    """What in a model spec could name a file or folder: the target (onnx:FILE, hf-*:DIR) and an open_clip
    PRETRAINED (openclip:ARCH/FILE)."""
    target = spec.partition(":")[2]
    return [t for t in (target, target.partition("/")[2]) if t]


def _looks_like_path(text: str) -> bool:
    return text.startswith(("/", "~", ".")) or os.path.exists(text)


def spec_files(spec: str) -> list[str]:
    """The parts of a model spec that name a file or folder on this machine (none for a listed tag or a hub id)."""
    return [p for p in _spec_paths(str(spec)) if _looks_like_path(p)]


def check_model_spec(spec: str, listed: Iterable[str], roots: Iterable[Path]) -> str:
    """`spec` when the app may load it: one of the `listed` specs, or one whose file or folder lies under `roots`;
    ProjectError otherwise. A spec naming a path is checked like a typed path, whoever offered it."""
    roots = list(roots)
    if spec in set(listed):
        return spec
    paths = spec_files(spec)
    if paths:
        for p in paths:
            check_path(p, roots, f"the model file of {spec}:")
        return spec
    raise ProjectError(
        f"{spec} is not a model this app lists; choose one in the Model tab's list, or put its files under "
        "one of the folders this server reads"
    )
