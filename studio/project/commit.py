"""Committing a project's edits so that a refused or failed edit changes nothing, and a killed one is finished.

An edit that moves files (an upload adds images, a delete moves one into `.trash/`) used to move them first and
save the labels after: when the save was refused (another studio had saved) or failed (a full disk), the files had
moved anyway and `labels.json` no longer described `images/`. Now, under the project's lock:

1. added images wait in a staging folder, `.incoming/<id>/`, each with a line in its `journal.jsonl` (the intent:
   the file's name, label and split); a `.owner` lock shows the writing process is alive;
2. the save checks the disk stamp first (refused: the staged files are dropped, nothing else was touched);
3. it writes `.commit.json` — every move and the new JSON files — then moves, then writes, then deletes it;
4. a failure in 3 moves everything back; a process killed in 3 leaves `.commit.json`, which the next opener (or
   saver) finishes; a process killed before 3 leaves a staging folder whose owner lock is free, and the next open
   adds its journalled images with their labels.

Both journals are replayed from a folder the user may have received from someone else (a zip, a git repository, a
data set), so they are read as untrusted data (`JournalRefused`): every path must be relative, normalised, of a
kind a commit writes (the two JSON files, `images/<name>`, `.trash/<name>`, `.incoming/<id>/<name>`) and, its
folders' symbolic links resolved, inside the project; the journal files, lock files and staged files must not be
links. A journal that breaks any of it is set aside (renamed `….refused`, a link renamed, never followed) before
anything is moved or written, and the open that found it fails saying so. Nothing outside the project is read,
written or moved.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import shutil
import stat
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from studio.atomic import write_bytes_atomic, write_text_atomic
from studio.project.format import MAX_JSON_BYTES, ProjectError

INCOMING_DIR = ".incoming"
COMMIT_FILE = ".commit.json"
JOURNAL = "journal.jsonl"
OWNER = ".owner"
REFUSED = ".refused"  # the suffix of a journal set aside

#: What a commit journal may name: the first part of a path → how many parts such a path has. The JSON files are
#: studio.project's PROJECT_FILE and LABELS_FILE, the folders its IMAGES_DIR and TRASH_DIR (all flat).
WRITTEN = {"project.json": 1, "labels.json": 1}
MOVED_FROM = {"images": 2, ".trash": 2, INCOMING_DIR: 3}
MOVED_TO = {"images": 2, ".trash": 2}
#: The largest journal read: both JSON files' text, and a line per staged image.
MAX_JOURNAL_BYTES = 3 * MAX_JSON_BYTES
#: The most lines an upload journal and moves a commit journal may hold, counted before either is parsed: far
#: above one edit of the studio's (an upload batch saves every 256 images, a zip holds at most 5 000), far below
#: what costs an open minutes (10⁶ moves took 133 s to check, 15 000 lines naming one staged file 39 s a time).
MAX_JOURNAL_LINES = 100_000
#: A file system's longest name (bytes) and path: a journal naming a longer one is refused, not an OSError.
NAME_MAX, PATH_MAX = 255, 4096


class JournalRefused(ProjectError):
    """A commit or upload journal names a path the studio never writes (outside the project, or not one of its
    files): it was set aside unread into action, and nothing was moved or written."""


def open_lock(path: Path, mode: str = "a") -> Any:
    """Open a lock file (`.lock`, `.owner`) in the project without following a link: a planted link would make the
    open create or touch a file outside the project."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_NOFOLLOW | os.O_CLOEXEC, 0o666)
    except OSError as err:
        if os.path.islink(path):
            raise JournalRefused(
                f"{path}: a symbolic link (to {os.readlink(path)}); the studio's lock files are plain files, "
                "so this project folder was not made by the studio as it is: remove the link"
            ) from None
        raise err
    return os.fdopen(fd, mode)


class Staging:
    """Images added to one Project object and not saved yet: written once, moved into images/ by the save."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.dir: Path | None = None
        self._owner: Any = None
        self.files: dict[str, Path] = {}  # final name in images/ → staged file
        self._count = 0  # never reused: a dropped file's number stays taken

    def __deepcopy__(self, memo: dict) -> Staging:
        """A copy of the project (a background job's snapshot) reads the same staged files; it owns no lock."""
        return self

    def add(self, name: str, data: bytes, label: int | None, split: str) -> Path:
        if self.dir is None:
            self.dir = self.root / INCOMING_DIR / uuid.uuid4().hex
            self.dir.mkdir(parents=True)
            self._owner = open_lock(self.dir / OWNER)  # held open: the lock lives as long as we do
            fcntl.flock(self._owner, fcntl.LOCK_EX)
        path = self.dir / f"{self._count:06d}{os.path.splitext(name)[1]}"
        self._count += 1
        write_bytes_atomic(path, data)
        with open(
            self.dir / JOURNAL, "a", encoding="utf-8"
        ) as fh:  # after the file: a line names a whole file
            fh.write(json.dumps({"staged": path.name, "file": name, "label": label, "split": split}) + "\n")
        self.files[name] = path
        return path

    def rename(self, old: str, new: str) -> None:
        self.files[new] = self.files.pop(old)

    def drop(self, name: str) -> None:
        path = self.files.pop(name, None)
        if path is not None:
            path.unlink(missing_ok=True)

    def close(self) -> None:
        """Forget the staging folder: after a commit (its files have moved) or a refusal (they are dropped)."""
        if self.dir is not None:
            shutil.rmtree(self.dir, ignore_errors=True)
            with contextlib.suppress(OSError):
                self._owner.close()
            with contextlib.suppress(OSError):
                (self.root / INCOMING_DIR).rmdir()
        self.dir, self._owner, self.files = None, None, {}


@contextlib.contextmanager
def orphans(root: Path) -> Iterator[list[tuple[dict, Path]]]:
    """The journalled images of staging folders whose process is gone, held (locked) while the caller adds them;
    the folders are removed when the block ends without an exception. JournalRefused (the folder set aside) when a
    journal or its folder is not what Staging writes."""
    incoming = root / INCOMING_DIR
    held: list[tuple[Path, Any]] = []
    found: list[tuple[dict, Path]] = []
    try:
        if os.path.islink(incoming):
            raise _refuse(root, incoming, f"a symbolic link (to {os.readlink(incoming)})")
        for folder in sorted(incoming.iterdir()) if incoming.is_dir() else []:
            if folder.name.endswith(REFUSED):
                continue
            if os.path.islink(folder):
                raise _refuse(root, folder, f"a symbolic link (to {os.readlink(folder)})")
            if not folder.is_dir():
                continue
            fh = _open_owner(root, folder)
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:  # its writer is alive (another studio mid-upload): not ours to finish
                fh.close()
                continue
            held.append((folder, fh))
            found.extend(_staged_files(root, folder))
        yield found
        for folder, _ in held:
            shutil.rmtree(folder, ignore_errors=True)
        with contextlib.suppress(OSError):
            incoming.rmdir()
    finally:
        for _, fh in held:
            fh.close()


def _open_owner(root: Path, folder: Path) -> Any:
    try:
        return open_lock(folder / OWNER)
    except JournalRefused:
        raise _refuse(
            root, folder, f"its {OWNER} is a symbolic link (to {os.readlink(folder / OWNER)})"
        ) from None


def _staged_files(root: Path, folder: Path) -> list[tuple[dict, Path]]:
    """The journal's lines whose staged file is there; JournalRefused unless every line names a plain file of
    this folder."""
    found = []
    seen: set[str] = set()
    for line in _journal_lines(root, folder, folder / JOURNAL):
        staged = line.get("staged")
        if not isinstance(staged, str) or not _plain_name(staged):
            raise _refuse(root, folder, f"a line stages {staged!r}, not a plain file name of this folder")
        if staged in seen:  # Staging never reuses a number: one staged file named twice is not its journal
            raise _refuse(root, folder, f"{staged!r} is staged by more than one line")
        seen.add(staged)
        path = folder / staged
        if os.path.islink(path):
            raise _refuse(root, folder, f"{staged!r} is a symbolic link (to {os.readlink(path)})")
        if path.is_file() and isinstance(line.get("file"), str):
            found.append((line, path))
    return found


def _plain_name(name: str) -> bool:
    return (
        bool(name)
        and name not in (".", "..")
        and "/" not in name
        and "\\" not in name
        and "\x00" not in name
        and _name_bytes(name) <= NAME_MAX
    )


def _name_bytes(name: str) -> int:
    return len(name.encode("utf-8", "surrogatepass"))


def _journal_lines(root: Path, folder: Path, path: Path) -> list[dict]:
    out: list[dict] = []
    if os.path.islink(path):
        raise _refuse(root, folder, f"its {JOURNAL} is a symbolic link (to {os.readlink(path)})")
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode) or st.st_size > MAX_JOURNAL_BYTES:
            raise _refuse(
                root, folder, f"its {JOURNAL} is not a plain file under {MAX_JOURNAL_BYTES // 10**6} MB"
            )
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return out
    if text.count("\n") > MAX_JOURNAL_LINES:  # counted before a line is parsed
        raise _refuse(root, folder, f"its {JOURNAL} holds over {MAX_JOURNAL_LINES:,} lines")
    for line in text.splitlines():
        try:
            item = json.loads(line)
        except (ValueError, RecursionError):
            continue  # the last line of a writer killed mid-write
        if isinstance(item, dict):
            out.append(item)
    return out


def _refuse(root: Path, path: Path, why: str) -> JournalRefused:
    """Set `path` (a journal, a staging folder, or a link to one) aside under a `.refused` name and say why; the
    rename is of the name itself, inside the project, so a link is renamed and never followed."""
    aside = path.with_name(path.name + REFUSED)
    n = 1
    while os.path.lexists(aside):
        aside = path.with_name(f"{path.name}{REFUSED}.{n}")
        n += 1
    try:
        os.rename(path, aside)
        kept = f"set aside as {aside.relative_to(root)}"
    except OSError as err:
        kept = f"it could not be set aside ({err.strerror or err}): remove it by hand"
    return JournalRefused(
        f"{root}: {path.relative_to(root)} (an unfinished edit the studio replays on open): {why}. The studio "
        "never writes that — this project folder may come from someone else — so it was not replayed: nothing was "
        f"moved or written; {kept}, and the next open reads the project as its files are"
    )


#: A JSON file's new text written ahead of a commit (`.labels.json.<id>.tmp`), and the old one set aside under it
#: (`….was.tmp`) while the new one is renamed in: the stale-temp sweep of an open (studio.project.folder) knows both.
_AHEAD = re.compile(r"\.(project|labels)\.json\.[0-9a-f]{32}\.tmp")


class _Ahead(str):
    """In a checked journal's files: the name of a file written ahead, to be renamed in (not a text to write)."""


def _was(ahead: str) -> str:
    return ahead[: -len(".tmp")] + ".was.tmp"


def _write_ahead(path: Path, data: bytes, like: Path) -> None:
    """A new file (never a link, never an existing one), fsynced; removed again if it cannot be written whole."""
    try:
        mode = os.stat(like).st_mode & 0o777
    except OSError:
        mode = 0o644
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, mode)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view) :]
        os.fsync(fd)
    except BaseException:
        os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(path)
        raise
    os.close(fd)


def apply(root: Path, moves: list[tuple[Path, Path]], files: dict[str, str]) -> None:
    """Move files and write the JSON files as one change (the caller holds the project lock).

    Write-ahead, then rename, so that undoing needs no new space (a full disk failed the old undo, which wrote
    labels.json back): the new JSON texts are written beside their files and fsynced, then `.commit.json` names
    the moves and those files, then the moves and the renames happen — renames only, which a full disk does not
    refuse. On an exception every rename is undone (renames again) and the exception goes on; only if the undo
    fails too is `.commit.json` left, and `finish` completes the edit at the next open.
    """
    if not moves and not files:
        return
    tag = uuid.uuid4().hex
    ahead = {name: f".{name}.{tag}.tmp" for name in files}
    journal = {
        "moves": [[str(src.relative_to(root)), str(dst.relative_to(root))] for src, dst in moves],
        "ahead": ahead,
    }
    real = Path(os.path.realpath(root))
    folders: dict[str, Path] = {}
    for src, dst in journal["moves"]:  # a planted link (.trash/ or images/ out of the project) moves nothing
        why = path_problem(real, src, MOVED_FROM, folders) or path_problem(real, dst, MOVED_TO, folders)
        if why:
            raise ProjectError(
                f"{root}: moving {src} to {dst}: a path that {why}; the studio moves files only inside the project"
            )
    written: list[str] = []
    try:
        for name, text in files.items():
            _write_ahead(root / ahead[name], text.encode("utf-8"), root / name)
            written.append(name)
        _fsync_dir(root)
        write_text_atomic(root / COMMIT_FILE, json.dumps(journal))
    except BaseException:  # nothing has moved: drop what was written ahead
        for name in written:
            with contextlib.suppress(OSError):
                os.unlink(root / ahead[name])
        raise
    done: list[tuple[Path, Path]] = []
    renamed: list[str] = []
    try:
        for src, dst in moves:
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)
            done.append((src, dst))
        for folder in {dst.parent for _, dst in moves}:
            _fsync_dir(folder)  # the renames are durable before the labels that describe them
        for name in files:
            renamed.append(name)
            if os.path.lexists(root / name):
                # a second name for the old file (no new space), never a rename: a reader always finds the file
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(root / _was(ahead[name]))
                os.link(root / name, root / _was(ahead[name]), follow_symlinks=False)
            os.replace(root / ahead[name], root / name)
        _fsync_dir(root)
    except BaseException:
        _undo(root, done, renamed, ahead)
        raise
    for name in files:
        with contextlib.suppress(OSError):
            os.unlink(root / _was(ahead[name]))
    (root / COMMIT_FILE).unlink(missing_ok=True)


def _undo(root: Path, done: list[tuple[Path, Path]], renamed: list[str], ahead: dict[str, str]) -> None:
    """Rename back what `apply` renamed, each step on its own (one failing does not skip the others); the journal
    and the files written ahead go only when every step worked, else `finish` completes the edit instead."""
    failed = False
    for name in reversed(renamed):
        target, was = root / name, root / _was(ahead[name])
        try:
            if os.path.lexists(was):
                if os.path.lexists(target) and os.path.samestat(os.lstat(was), os.lstat(target)):
                    # the rename never happened, and rename(2) of one link onto another does nothing
                    os.unlink(was)
                else:
                    os.replace(was, target)
            elif not os.path.lexists(root / ahead[name]):  # the file was new: this commit made it
                target.unlink(missing_ok=True)
        except OSError:
            failed = True
    for src, dst in reversed(done):
        try:
            os.replace(dst, src)
        except OSError:
            failed = True
    if failed:
        return  # .commit.json stays: the next open finishes the edit rather than leave it half done
    for temp in ahead.values():
        with contextlib.suppress(OSError):
            os.unlink(root / temp)
    with contextlib.suppress(OSError):
        (root / COMMIT_FILE).unlink()


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def finish(root: Path) -> bool:
    """Complete a commit whose writer was killed half-way (the caller holds the project lock); True if there was one.
    JournalRefused (the journal set aside, nothing done) when it names anything but the project's own files; a
    ProjectError (the journal kept, for the next open) when the disk cannot take the rest of the edit now."""
    path = root / COMMIT_FILE
    if not os.path.lexists(path):
        return False
    if os.path.islink(path):
        raise _refuse(root, path, f"a symbolic link (to {os.readlink(path)})")
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode) or st.st_size > MAX_JOURNAL_BYTES:
            raise _refuse(root, path, f"not a plain file under {MAX_JOURNAL_BYTES // 10**6} MB")
        journal = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return False
    except (
        OSError,
        ValueError,
        RecursionError,
    ):  # killed while writing the journal itself: nothing had moved yet
        path.unlink(missing_ok=True)
        return False
    moves, files = _checked_journal(root, journal)
    try:
        for src, dst in moves:
            s, d = root / src, root / dst
            if os.path.lexists(s) and not os.path.lexists(d):
                d.parent.mkdir(parents=True, exist_ok=True)
                os.replace(s, d)
        for name, text in files.items():
            if not isinstance(text, _Ahead):  # an older studio's journal: the text itself
                write_text_atomic(root / name, text)
                continue
            temp = root / text
            if os.path.islink(temp) or (os.path.lexists(temp) and not temp.is_file()):
                raise _refuse(root, path, f"the file written ahead for {name!r} is a link or not a file")
            if os.path.lexists(temp):  # else renamed in already
                os.replace(temp, root / name)
            with contextlib.suppress(OSError):
                os.unlink(root / _was(text))
    except OSError as err:
        raise ProjectError(
            f"{root}: an edit that was cut short could not be finished ({err.strerror or err}; is the disk full?). "
            f"Its journal {COMMIT_FILE} is kept and the edit is finished at the next open: free some space and "
            "open the project again"
        ) from None
    path.unlink(missing_ok=True)
    return True


def _checked_journal(root: Path, journal: Any) -> tuple[list[tuple[str, str]], dict[str, str]]:
    """The journal's moves and files when every path is one a commit writes, inside the project; else it is set
    aside and JournalRefused says which path and why."""
    real = Path(os.path.realpath(root))
    path = root / COMMIT_FILE
    folders: dict[str, Path] = {}

    def check(rel: Any, kinds: dict[str, int], what: str) -> str:
        why = path_problem(real, rel, kinds, folders)
        if why:
            raise _refuse(root, path, f"{what} {str(rel)[:300]!r} {why}")
        return rel

    if not isinstance(journal, dict):
        raise _refuse(root, path, "not a JSON object")
    moves, files = journal.get("moves", []), journal.get("files", {})
    ahead = journal.get("ahead", {})
    if not isinstance(moves, list) or not isinstance(files, dict) or not isinstance(ahead, dict):
        raise _refuse(root, path, "'moves' must be a list, 'files' and 'ahead' objects")
    if len(moves) > MAX_JOURNAL_LINES:
        raise _refuse(root, path, f"it holds {len(moves):,} moves; the limit is {MAX_JOURNAL_LINES:,}")
    out_moves = []
    sources: set[str] = set()
    targets: set[str] = set()
    for move in moves:
        if not isinstance(move, list) or len(move) != 2:
            raise _refuse(root, path, f"a move {str(move)[:300]!r} is not a [from, to] pair")
        src, dst = check(move[0], MOVED_FROM, "moves"), check(move[1], MOVED_TO, "moves a file to")
        if src in sources or dst in targets:  # a commit moves each file once, each to its own name
            raise _refuse(root, path, f"the move of {src[:300]!r} to {dst[:300]!r} repeats a file")
        sources.add(src)
        targets.add(dst)
        out_moves.append((src, dst))
    for name, text in files.items():
        check(name, WRITTEN, "writes")
        if not isinstance(text, str):
            raise _refuse(root, path, f"the text for {name!r} is not a string")
    for name, temp in ahead.items():
        check(name, WRITTEN, "writes")
        if not isinstance(temp, str) or not _AHEAD.fullmatch(temp) or not temp.startswith(f".{name}."):
            raise _refuse(root, path, f"the file written ahead for {name!r} is {str(temp)[:300]!r}")
    return out_moves, {**files, **{name: _Ahead(temp) for name, temp in ahead.items()}}


def path_problem(
    real_root: Path, rel: Any, kinds: dict[str, int], folders: dict[str, Path] | None = None
) -> str | None:
    """Why `rel` is not a path of one of `kinds` inside the project whose resolved folder is `real_root` (None
    when it is). Its folders are resolved (symlinks followed); its last part is acted on as a name, never followed.
    `folders`: resolved folders remembered across the calls of one journal (a journal's moves share a few)."""
    if not isinstance(rel, str) or not rel:
        return "is not a path"
    if "\x00" in rel or "\\" in rel:
        return "holds a NUL byte or a backslash"
    if os.path.isabs(rel):
        return "is an absolute path"
    parts = rel.split("/")
    if any(p in ("", ".", "..") for p in parts):
        return "is not a normalised relative path (it holds '..', '.' or an empty part)"
    if kinds.get(parts[0]) != len(parts):
        return (
            "is not a file the studio writes there ("
            + ", ".join(k if n == 1 else k + "/…" for k, n in kinds.items())
            + ")"
        )
    if _name_bytes(rel) > PATH_MAX or any(_name_bytes(p) > NAME_MAX for p in parts):
        return f"has a name over {NAME_MAX} bytes (no file system holds such a name)"
    parent = os.path.dirname(rel)
    folder = folders.get(parent) if folders is not None else None
    if folder is None:
        folder = Path(os.path.realpath(real_root / parent))
        if folders is not None:
            folders[parent] = folder
    if folder != real_root and not folder.is_relative_to(real_root):
        return f"lies outside the project once its folders' symbolic links are followed (in {folder})"
    return None
