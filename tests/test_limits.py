"""Issue 11 §2: no small file can exhaust memory. Every bomb is decoded in a child process under an address-space
limit (resource.setrlimit), so a regression ends that child with an error, never the test machine."""

from __future__ import annotations

import os
import resource
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest

from studio import imageio
from studio.prompts import MAX_PROMPTS, TemplateError, count_prompts, expand

REPO = Path(__file__).resolve().parents[1]
MEMORY_LIMIT = 2_000_000_000  # each bomb below asks for ~2.7 GB: under this limit it can only be refused


def _limited(code: str, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))

    env = {**os.environ, "PYTHONPATH": str(REPO)}
    env.pop("OPENCV_IO_MAX_IMAGE_PIXELS", None)
    return subprocess.run(
        [sys.executable, "-c", code, *args],
        preexec_fn=cap,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        cwd=REPO,
    )


READ = """
import sys
from studio import imageio
try:
    imageio.read_image(sys.argv[1])
except imageio.ImageError as err:
    print("REFUSED:", err)
else:
    print("DECODED")
"""


def _png(w: int, h: int) -> bytes:
    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"")) + chunk(b"IEND", b"")
    )


def _bmp_rle(w: int, h: int) -> bytes:
    """An 8-bit RLE BMP whose pixel data is only the end-of-bitmap code."""
    palette, data = b"\0\0\0\0" * 256, b"\x00\x01"
    offset = 14 + 40 + len(palette)
    head = b"BM" + struct.pack("<IHHI", offset + len(data), 0, 0, offset)
    info = struct.pack("<IiiHHIIiiII", 40, w, h, 1, 8, 1, len(data), 0, 0, 256, 0)
    return head + info + palette + data


def _encoded(ext: str) -> bytearray:
    import cv2

    ok, buf = cv2.imencode(ext, np.zeros((8, 8, 3), np.uint8))
    assert ok
    return bytearray(buf.tobytes())


def _jpeg_fill_byte(w: int, h: int) -> bytes:
    """A small JPEG declaring w×h, with a fill byte (0xFF) before its SOF marker — legal, and it hid the size."""
    data = _encoded(".jpg")
    i = data.find(b"\xff\xc0")
    data[i + 5 : i + 9] = struct.pack(">HH", h, w)
    return bytes(data[:i]) + b"\xff" + bytes(data[i:])


def _tiff(w: int, h: int) -> bytes:
    data = _encoded(".tiff")
    order = "<" if data[:2] == b"II" else ">"
    ifd = struct.unpack(order + "I", data[4:8])[0]
    (n,) = struct.unpack(order + "H", data[ifd : ifd + 2])
    for k in range(n):
        e = ifd + 2 + 12 * k
        tag, typ = struct.unpack(order + "HH", data[e : e + 4])
        if tag in (256, 257):
            fmt = order + ("H" if typ == 3 else "I")
            data[e + 8 : e + 8 + struct.calcsize(fmt)] = struct.pack(fmt, w if tag == 256 else h)
    return bytes(data)


def _webp_vp8x(w: int, h: int) -> bytes:
    body = (
        b"VP8X"
        + struct.pack("<I", 10)
        + bytes(4)
        + (w - 1).to_bytes(3, "little")
        + (h - 1).to_bytes(3, "little")
    )
    body += b"VP8L" + struct.pack("<I", 5) + b"\x2f" + bytes(4) + b"\0"
    return b"RIFF" + struct.pack("<I", 4 + len(body)) + b"WEBP" + body


BOMBS = {
    "png": lambda: _png(30000, 30000),
    "bmp": lambda: _bmp_rle(30000, 30000),
    "jpg": lambda: _jpeg_fill_byte(30000, 30000),
    "tiff": lambda: _tiff(30000, 30000),
    "webp": lambda: _webp_vp8x(16000, 16000),
}


@pytest.mark.parametrize("kind", sorted(BOMBS))
def test_a_small_bomb_of_every_format_is_refused_from_its_header(kind, tmp_path):
    data = BOMBS[kind]()
    assert len(data) < 2000
    size = imageio._header_size(data)
    assert size is not None and size[0] * size[1] > imageio.MAX_PIXELS
    path = tmp_path / f"bomb.{kind}"
    path.write_bytes(data)
    done = _limited(READ, str(path))
    assert "REFUSED:" in done.stdout, done.stdout + done.stderr
    assert "over the limit" in done.stdout and "bomb" in done.stdout


def test_opencv_refuses_oversized_images_itself_once_studio_is_imported():
    """The backstop for headers we cannot read: OPENCV_IO_MAX_IMAGE_PIXELS, set before cv2 is imported."""
    code = """
import sys, numpy as np
import studio
import cv2
import os
print("ENV", os.environ.get("OPENCV_IO_MAX_IMAGE_PIXELS"))
try:
    cv2.imdecode(np.frombuffer(open(sys.argv[1], "rb").read(), np.uint8), cv2.IMREAD_COLOR)
except cv2.error as err:
    print("CV2:", str(err).strip().splitlines()[-1])
"""
    import tempfile

    with tempfile.NamedTemporaryFile(suffix=".bmp") as fh:
        fh.write(_bmp_rle(30000, 30000))
        fh.flush()
        done = _limited(code, fh.name)
    assert f"ENV {imageio.MAX_PIXELS}" in done.stdout, done.stdout + done.stderr
    assert "MAX_IMAGE_PIXELS" in done.stdout and "Insufficient memory" not in done.stdout


def test_a_user_set_smaller_opencv_cap_is_kept():
    code = "import os, studio; print(os.environ['OPENCV_IO_MAX_IMAGE_PIXELS'])"
    env = {**os.environ, "PYTHONPATH": str(REPO), "OPENCV_IO_MAX_IMAGE_PIXELS": "1000"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == "1000"


@pytest.mark.parametrize("shape", [(1, 300_000), (300_000, 1), (10, 201)])
def test_images_narrower_than_20_to_1_are_refused_before_decoding(shape):
    data = _png(shape[1], shape[0])
    with pytest.raises(imageio.ImageError, match="20:1"):
        imageio.decode_image(data, "narrow.png")


def test_a_narrow_image_is_refused_in_a_pnm_too_and_20_to_1_is_accepted():
    import cv2

    ok, ppm = cv2.imencode(".ppm", np.zeros((2, 41, 3), np.uint8))  # its header is read as well now
    assert ok and imageio._header_size(ppm.tobytes()) == (41, 2)
    with pytest.raises(imageio.ImageError, match="20:1"):
        imageio.decode_image(ppm.tobytes(), "wide.ppm")
    ok = imageio.decode_image(imageio.encode_png(np.zeros((2, 40, 3), np.uint8)), "ok.png")
    assert ok.shape == (2, 40, 3)


def test_a_fifo_named_jpg_is_refused_without_hanging(tmp_path):
    fifo = tmp_path / "camera.jpg"
    os.mkfifo(fifo)
    done = _limited(READ, str(fifo), timeout=20)
    assert "REFUSED:" in done.stdout and "FIFO" in done.stdout and "not a regular file" in done.stdout


def test_a_symlink_to_dev_zero_is_refused(tmp_path):
    link = tmp_path / "zero.jpg"
    link.symlink_to("/dev/zero")
    done = _limited(READ, str(link), timeout=20)
    assert "REFUSED:" in done.stdout and "a device, not a regular file" in done.stdout


def test_a_huge_sparse_file_is_refused_from_its_size_without_reading_it(tmp_path):
    sparse = tmp_path / "huge.jpg"
    with open(sparse, "wb") as fh:
        fh.truncate(6 * 1024**3)
    done = _limited(READ, str(sparse), timeout=20)
    assert "REFUSED:" in done.stdout and "6442.5 MB; the limit is 50 MB" in done.stdout


def test_a_dangling_symlink_is_named_as_such(tmp_path):
    link = tmp_path / "gone.jpg"
    link.symlink_to(tmp_path / "nowhere.jpg")
    with pytest.raises(imageio.ImageError, match="dangling"):
        imageio.read_image(link)


def test_the_size_limit_is_50_mb_in_the_message_and_in_bytes():
    assert imageio.MAX_FILE_BYTES == 50_000_000
    with pytest.raises(imageio.ImageError, match="the limit is 50 MB"):
        imageio.decode_image(b"\0" * (imageio.MAX_FILE_BYTES + 1), "big.png")


# --- template expansion ------------------------------------------------------------------------------------------

BOMB_TEMPLATE = "Is the " + " ".join(["{a, b, c, d, e, f, g, h, i, j}"] * 7) + " door [open, closed]?"


def test_a_template_bomb_is_counted_not_expanded_and_the_count_is_in_the_message():
    assert len(BOMB_TEMPLATE) < 250
    assert count_prompts([BOMB_TEMPLATE]) == 2 * 10**7
    with pytest.raises(TemplateError, match="20,000,000 prompts; the limit is 5,000"):
        expand([BOMB_TEMPLATE])


def test_templates_are_limited_together_not_only_one_by_one():
    one = "Is the {a, b, c, d, e, f, g, h, i, j} {a, b, c, d, e, f, g, h, i, j} {a, b, c, d, e} door [open, closed]?"
    assert count_prompts([one]) == 1000
    assert len(expand([one])) == 1000
    with pytest.raises(TemplateError, match=f"6,000 prompts; the limit is {MAX_PROMPTS:,}"):
        expand([one] * 6)


def test_narrow_images_are_refused_at_import_upload_and_predict(tmp_path):
    from studio.project import create_project
    from studio.runtime.predict import as_rgb

    narrow = imageio.encode_png(np.zeros((2, 300, 3), np.uint8))
    good = imageio.encode_png(np.zeros((16, 16, 3), np.uint8))
    for state in ("open", "closed"):
        (tmp_path / "src" / state).mkdir(parents=True)
        (tmp_path / "src" / state / "good.png").write_bytes(good)
    (tmp_path / "src" / "open" / "narrow.png").write_bytes(narrow)
    project = create_project(tmp_path / "p", images_from=tmp_path / "src")
    assert len(project.images) == 2
    assert any("20:1" in line and "narrow.png" in line for line in project.import_problems)
    with pytest.raises(imageio.ImageError, match="20:1"):
        project.add_image(narrow, "upload.png")
    with pytest.raises(imageio.ImageError, match="20:1"):
        as_rgb(np.zeros((1, 300, 3), np.uint8))
    assert as_rgb(np.zeros((15, 300, 3), np.uint8)).shape == (15, 300, 3)


def test_a_template_bomb_typed_into_the_prompts_tab_is_refused_and_never_saved(tmp_path):
    from studio.app import actions
    from studio.app.state import AppState
    from studio.project import create_project, load_project

    create_project(tmp_path / "p", template="room")
    before = (tmp_path / "p" / "project.json").read_bytes()
    state = AppState()
    actions.open_project(state, tmp_path / "p")
    prompts, draft = actions.edit_templates(state, "vqa", BOMB_TEMPLATE)
    assert prompts is None and not draft.saved
    assert "20,000,000 prompts" in draft.error
    assert (tmp_path / "p" / "project.json").read_bytes() == before
    assert load_project(tmp_path / "p").vqa_templates == state.project.vqa_templates


# --- project files -----------------------------------------------------------------------------------------------


def test_max_shift_true_is_refused_not_taken_as_1(tmp_path):
    import json

    from studio.project import ProjectError, create_project, load_project

    create_project(tmp_path / "p")
    data = json.loads((tmp_path / "p" / "project.json").read_text())
    data["settings"]["max_shift"] = True
    (tmp_path / "p" / "project.json").write_text(json.dumps(data))
    with pytest.raises(ProjectError, match="settings.max_shift must be a number"):
        load_project(tmp_path / "p")


def test_dangling_symlinks_are_reported_at_import_and_at_load(tmp_path):
    from studio.project import create_project, load_project

    good = imageio.encode_png(np.zeros((16, 16, 3), np.uint8))
    for state in ("open", "closed"):
        (tmp_path / "src" / state).mkdir(parents=True)
        (tmp_path / "src" / state / "a.png").write_bytes(good)
    (tmp_path / "src" / "open" / "gone.png").symlink_to(tmp_path / "nowhere.png")
    project = create_project(tmp_path / "p", images_from=tmp_path / "src")
    assert any("gone.png" in line and "dangling" in line for line in project.import_problems)
    (project.images_dir / "lost.png").symlink_to(tmp_path / "elsewhere.png")
    reopened = load_project(tmp_path / "p")
    assert [(e.file, "does not exist" in why) for e, why in reopened.problems] == [("lost.png", True)]


def test_a_labels_file_that_is_a_fifo_or_dev_zero_is_refused_without_hanging(tmp_path):
    from studio.project import create_project

    create_project(tmp_path / "p")
    labels = tmp_path / "p" / "labels.json"
    labels.unlink()
    os.mkfifo(labels)
    code = "import sys; from studio.project import load_project\ntry:\n    load_project(sys.argv[1])\nexcept ValueError as e:\n    print('REFUSED:', e)"
    done = _limited(code, str(tmp_path / "p"), timeout=30)
    assert "REFUSED:" in done.stdout and "not a regular file" in done.stdout
    labels.unlink()
    labels.symlink_to("/dev/zero")
    done = _limited(code, str(tmp_path / "p"), timeout=30)
    assert "REFUSED:" in done.stdout and "not a regular file" in done.stdout
