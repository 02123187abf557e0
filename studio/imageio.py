"""Decoding images safely, and the content hash that identifies an image everywhere (cache keys, RGBShift seeds).

Images travel as H×W×3 uint8 RGB arrays. OpenCV decodes in BGR; the flip happens here and nowhere else.

A small file can ask for a huge amount of memory, so every limit is checked before the expensive step: the file is
stat'ed before it is opened (a FIFO, a device or a symlink to /dev/zero is refused) and read only up to the size
cap; the header's width and height are checked against the pixel cap and the aspect-ratio cap before decoding
(PNG, JPEG, BMP, TIFF, WebP); OpenCV's own cap (OPENCV_IO_MAX_IMAGE_PIXELS, set in studio/__init__.py) backs this
up for any header we cannot read. The aspect-ratio cap exists because the models resize the shortest side: a
300000×1 image passes the pixel cap and then becomes gigabytes.
"""

from __future__ import annotations

import hashlib
import os
import stat
from pathlib import Path

import numpy as np

from studio import MAX_IMAGE_PIXELS

#: Largest accepted file, in bytes (50 MB), and decoded size, in pixels: a decompression bomb is refused before it
#: eats memory.
MAX_FILE_BYTES = 50_000_000
MAX_PIXELS = MAX_IMAGE_PIXELS
#: Longest side over shortest side: beyond this the models' shortest-side resize would make the image enormous.
MAX_ASPECT = 20
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp", ".tif", ".tiff")


class ImageError(ValueError):
    """An image that cannot be used; the message names the file and says why."""


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    i = 2
    while i + 9 < len(data):
        if data[i] != 0xFF:
            i += 1
            continue
        marker = data[i + 1]
        if marker == 0xFF:  # a fill byte: markers may be preceded by any number of them
            i += 1
            continue
        if marker in (0xD8, 0x01, 0x00) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        seg = int.from_bytes(data[i + 2 : i + 4], "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            h = int.from_bytes(data[i + 5 : i + 7], "big")
            w = int.from_bytes(data[i + 7 : i + 9], "big")
            return w, h
        i += 2 + seg
    return None


def _tiff_size(data: bytes) -> tuple[int, int] | None:
    order = "little" if data[:2] == b"II" else "big"
    ifd = int.from_bytes(data[4:8], order)
    if ifd + 2 > len(data):
        return None
    n = int.from_bytes(data[ifd : ifd + 2], order)
    found: dict[int, int] = {}
    for k in range(min(n, 512)):
        e = ifd + 2 + 12 * k
        if e + 12 > len(data):
            break
        tag, typ = int.from_bytes(data[e : e + 2], order), int.from_bytes(data[e + 2 : e + 4], order)
        if tag in (256, 257):
            width = 2 if typ == 3 else 4
            found[tag] = int.from_bytes(data[e + 8 : e + 8 + width], order)
    if 256 in found and 257 in found:
        return found[256], found[257]
    return None


def _webp_size(data: bytes) -> tuple[int, int] | None:
    chunk, body = data[12:16], data[20:]
    if chunk == b"VP8X" and len(body) >= 10:
        return int.from_bytes(body[4:7], "little") + 1, int.from_bytes(body[7:10], "little") + 1
    if chunk == b"VP8L" and len(body) >= 5 and body[0] == 0x2F:
        bits = int.from_bytes(body[1:5], "little")
        return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    if chunk == b"VP8 " and len(body) >= 10:
        return int.from_bytes(body[6:8], "little") & 0x3FFF, int.from_bytes(body[8:10], "little") & 0x3FFF
    return None


def _header_size(data: bytes) -> tuple[int, int] | None:
    """Width and height from a PNG, JPEG, BMP, TIFF or WebP header without decoding the pixels (None if not found)."""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24:
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if data[:2] == b"\xff\xd8":
        return _jpeg_size(data)
    if data[:2] == b"BM" and len(data) >= 26:
        # BITMAPINFOHEADER and later: signed 32-bit; a negative height means top-down rows. (OS/2 cores: 16-bit.)
        if int.from_bytes(data[14:18], "little") == 12:
            return int.from_bytes(data[18:20], "little"), int.from_bytes(data[20:22], "little")
        w = int.from_bytes(data[18:22], "little", signed=True)
        h = int.from_bytes(data[22:26], "little", signed=True)
        return abs(w), abs(h)
    if data[:4] in (b"II*\x00", b"MM\x00*") and len(data) >= 8:
        return _tiff_size(data)
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return _webp_size(data)
    return None


def check_size(w: int, h: int, name: str) -> None:
    """ImageError when w×h is over the pixel cap or narrower than MAX_ASPECT:1 (also for arrays a camera gives)."""
    if w * h > MAX_PIXELS:
        raise ImageError(
            f"{name}: {w}×{h} pixels is over the limit of {MAX_PIXELS:,} (a decompression bomb?)"
        )
    if min(w, h) > 0 and max(w, h) > MAX_ASPECT * min(w, h):
        raise ImageError(
            f"{name}: {w}×{h} pixels is narrower than the limit of {MAX_ASPECT}:1 between its sides "
            "(the models would resize its short side up to a huge image); crop it first"
        )


def decode_image(data: bytes, name: str = "<bytes>") -> np.ndarray:
    """Decode encoded image bytes to RGB uint8, refusing empty, oversized, too narrow, corrupt and non-image data."""
    import cv2  # local: keeps `import studio.imageio` cheap for tools that only hash

    if not data:
        raise ImageError(f"{name}: the file is empty")
    if len(data) > MAX_FILE_BYTES:
        raise ImageError(
            f"{name}: the file is {len(data) / 1e6:.1f} MB; the limit is {MAX_FILE_BYTES / 1e6:.0f} MB"
        )
    size = _header_size(data)
    if size is not None:
        check_size(size[0], size[1], name)
    try:
        arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    except cv2.error as err:  # OpenCV's own pixel cap, or a header it refuses
        too_big = "MAX_IMAGE_PIXELS" in str(err) or "validateInputImageSize" in str(err)
        raise ImageError(
            f"{name}: over the limit of {MAX_PIXELS:,} pixels (a decompression bomb?)"
            if too_big
            else f"{name}: not a readable image (corrupt, truncated, or not an image format OpenCV knows)"
        ) from None
    if arr is None:
        raise ImageError(
            f"{name}: not a readable image (corrupt, truncated, or not an image format OpenCV knows)"
        )
    check_size(arr.shape[1], arr.shape[0], name)
    return np.ascontiguousarray(arr[:, :, ::-1])


def read_file_bytes(path: str | os.PathLike, limit: int | None = None) -> bytes:
    """The bytes of a regular file of at most `limit` bytes (default MAX_FILE_BYTES); ImageError otherwise.

    The file is stat'ed before it is opened and read only up to the limit: a FIFO would hang a read, a symlink to
    /dev/zero or a sparse 6 GB file would fill memory before any size check.
    """
    path = Path(path)
    limit = MAX_FILE_BYTES if limit is None else limit
    try:
        st = os.stat(path)
    except FileNotFoundError:
        if os.path.islink(path):
            raise ImageError(
                f"{path}: a symbolic link to {os.readlink(path)}, which does not exist (a dangling link)"
            ) from None
        raise ImageError(f"{path}: cannot be read (no such file)") from None
    except OSError as err:
        raise ImageError(f"{path}: cannot be read ({err.strerror or err})") from err
    _check_regular(st, path, limit)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as err:
        raise ImageError(f"{path}: cannot be read ({err.strerror or err})") from err
    with os.fdopen(fd, "rb") as fh:
        _check_regular(os.fstat(fh.fileno()), path, limit)  # swapped between stat and open?
        try:
            data = fh.read(limit + 1)
        except OSError as err:
            raise ImageError(f"{path}: cannot be read ({err.strerror or err})") from err
    if len(data) > limit:
        raise ImageError(f"{path}: larger than the limit of {limit / 1e6:.0f} MB")
    return data


def _check_regular(st: os.stat_result, path: Path, limit: int) -> None:
    if not stat.S_ISREG(st.st_mode):
        what = (
            "a folder"
            if stat.S_ISDIR(st.st_mode)
            else "a pipe (FIFO)"
            if stat.S_ISFIFO(st.st_mode)
            else "a device"
            if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode)
            else "a socket or other special file"
        )
        raise ImageError(f"{path}: {what}, not a regular file")
    if st.st_size > limit:
        raise ImageError(f"{path}: the file is {st.st_size / 1e6:.1f} MB; the limit is {limit / 1e6:.0f} MB")


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read and decode an image file to RGB uint8; ImageError names the file when it cannot be used."""
    return decode_image(read_file_bytes(path), name=str(path))


def encode_png(rgb: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]))
    if not ok:
        raise ImageError("could not encode PNG")
    return buf.tobytes()


def content_hash(rgb: np.ndarray) -> str:
    """sha256 of the decoded pixels and their shape: the same picture gets the same id whatever its file name."""
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    h = hashlib.sha256()
    h.update(repr(rgb.shape).encode())
    h.update(rgb.tobytes())
    return h.hexdigest()
