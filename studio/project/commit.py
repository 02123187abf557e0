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
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from studio.atomic import write_bytes_atomic, write_text_atomic

INCOMING_DIR = ".incoming"
COMMIT_FILE = ".commit.json"
JOURNAL = "journal.jsonl"
OWNER = ".owner"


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
            self._owner = open(self.dir / OWNER, "a")  # noqa: SIM115  (held open: the lock lives as long as we do)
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
    the folders are removed when the block ends without an exception."""
    incoming = root / INCOMING_DIR
    held: list[tuple[Path, Any]] = []
    found: list[tuple[dict, Path]] = []
    try:
        for folder in sorted(incoming.iterdir()) if incoming.is_dir() else []:
            if not folder.is_dir():
                continue
            fh = open(folder / OWNER, "a")  # noqa: SIM115
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:  # its writer is alive (another studio mid-upload): not ours to finish
                fh.close()
                continue
            held.append((folder, fh))
            for line in _journal_lines(folder / JOURNAL):
                staged = folder / str(line.get("staged", ""))
                if staged.is_file() and isinstance(line.get("file"), str):
                    found.append((line, staged))
        yield found
        for folder, _ in held:
            shutil.rmtree(folder, ignore_errors=True)
        with contextlib.suppress(OSError):
            incoming.rmdir()
    finally:
        for _, fh in held:
            fh.close()


def _journal_lines(path: Path) -> list[dict]:
    out = []
    try:
        text = path.read_text(encoding="utf-8")
    except OSError:
        return out
    for line in text.splitlines():
        try:
            item = json.loads(line)
        except ValueError:
            continue  # the last line of a writer killed mid-write
        if isinstance(item, dict):
            out.append(item)
    return out


def apply(root: Path, moves: list[tuple[Path, Path]], files: dict[str, str]) -> None:
    """Move files and write the JSON files as one change (the caller holds the project lock).

    On an exception everything done is undone and the exception goes on; only if the undo fails too is
    `.commit.json` left for `finish` to complete.
    """
    if not moves and not files:
        return
    journal = {
        "moves": [[str(src.relative_to(root)), str(dst.relative_to(root))] for src, dst in moves],
        "files": files,
    }
    write_text_atomic(root / COMMIT_FILE, json.dumps(journal))
    done: list[tuple[Path, Path]] = []
    old: dict[str, bytes | None] = {}
    try:
        for src, dst in moves:
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)
            done.append((src, dst))
        for folder in {dst.parent for _, dst in moves}:
            _fsync_dir(folder)  # the renames are durable before the labels that describe them
        for name, text in files.items():
            try:
                old[name] = (root / name).read_bytes()
            except FileNotFoundError:
                old[name] = None
            write_text_atomic(root / name, text)
    except BaseException:
        try:
            for name, data in old.items():
                if data is None:
                    (root / name).unlink(missing_ok=True)
                else:
                    write_bytes_atomic(root / name, data)
            for src, dst in reversed(done):
                os.replace(dst, src)
            (root / COMMIT_FILE).unlink(missing_ok=True)
        except OSError:
            pass  # .commit.json stays: the next open finishes the edit rather than leave it half done
        raise
    (root / COMMIT_FILE).unlink(missing_ok=True)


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
    """Complete a commit whose writer was killed half-way (the caller holds the project lock); True if there was one."""
    path = root / COMMIT_FILE
    try:
        journal = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return False
    except (OSError, ValueError):  # killed while writing the journal itself: nothing had moved yet
        path.unlink(missing_ok=True)
        return False
    for src, dst in journal.get("moves", []):
        s, d = root / src, root / dst
        if s.exists() and not d.exists():
            d.parent.mkdir(parents=True, exist_ok=True)
            os.replace(s, d)
    for name, text in journal.get("files", {}).items():
        write_text_atomic(root / name, text)
    path.unlink(missing_ok=True)
    return True
