"""Issue 23 §6, the archive part: a zip's members are checked and committed one at a time, never all in memory.

The red team's case: a small zip of legal 4000×4000 PNGs written with stored deflate blocks (48 MB each once
inflated, a few kB each in the deflated zip). Holding every member's bytes while checking them took about 2 GB.
Here the upload runs in a child under RLIMIT_AS, as the image bombs in test_limits do: 16 such members (770 MB
together) under a limit that leaves room for two or three of them at a time."""

from __future__ import annotations

import json
import os
import resource
import struct
import subprocess
import sys
import zipfile
import zlib
from pathlib import Path

from studio.project import create_project

REPO = Path(__file__).resolve().parents[1]
SIDE = 4000
MEMBERS = 16
MEMORY_LIMIT = 1_000_000_000  # the interpreter, numpy and OpenCV take about 300 MB of it

UPLOAD = """
import sys
from studio.app import actions, upload_actions
from studio.app import upload_actions
from studio.app.state import AppState
state = AppState()
actions.open_project(state, sys.argv[1])
try:
    report = upload_actions.upload(state, "cards.zip", open(sys.argv[2], "rb").read())
except MemoryError:
    print("OUT OF MEMORY")
else:
    print("ADDED", len(report.added), "REFUSED", len(report.refused), report.error)
"""


def _stored_png(side: int, seed: int) -> bytes:
    """A PNG whose image data is zlib's stored blocks (no compression): side × side × 3 bytes and a little more."""

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    row = bytes(1 + side * 3)  # filter byte 0, then black pixels
    rows = bytearray(row * side)
    rows[1:4] = seed.to_bytes(3, "big")  # one pixel differs per member: no two are the same picture
    ihdr = struct.pack(">IIBBBBB", side, side, 8, 2, 0, 0, 0)
    idat = zlib.compress(bytes(rows), 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def _cards_zip(path: Path) -> None:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for i in range(MEMBERS):
            zf.writestr(f"open/card{i:02d}.png", _stored_png(SIDE, i + 1))


def test_a_zip_of_large_legal_images_is_committed_one_member_at_a_time(tmp_path):
    archive = tmp_path / "cards.zip"
    _cards_zip(archive)
    with zipfile.ZipFile(archive) as zf:
        inflated = sum(i.file_size for i in zf.infolist())
    assert archive.stat().st_size < 10_000_000 and inflated > 0.75 * MEMORY_LIMIT
    root = create_project(tmp_path / "p", positive="open", negative="closed").root

    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))

    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, "-c", UPLOAD, str(root), str(archive)],
        preexec_fn=cap,
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=REPO,
    )
    assert done.stdout.strip() == f"ADDED {MEMBERS} REFUSED 0 None", done.stdout + done.stderr[-3000:]
    labels = json.loads((root / "labels.json").read_text())["images"]
    assert [(e["file"], e["label"]) for e in labels] == [
        (f"open_card{i:02d}.png", "positive") for i in range(MEMBERS)
    ]
