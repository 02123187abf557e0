"""Decoding images safely, and the content hash that identifies an image everywhere (cache keys, RGBShift seeds).

Images travel as H×W×3 uint8 RGB arrays. OpenCV decodes in BGR; the flip happens here and nowhere else.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

#: Largest accepted file, in bytes, and decoded size, in pixels: a decompression bomb is refused before it eats memory.
MAX_FILE_BYTES = 50 * 1024 * 1024
MAX_PIXELS = 40_000_000
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp", ".tif", ".tiff")


class ImageError(ValueError):
    """An image that cannot be used; the message names the file and says why."""


def _header_size(data: bytes) -> tuple[int, int] | None:
    """Width and height from a PNG or JPEG header without decoding the pixels (None if not found)."""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24:
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if data[:2] == b"\xff\xd8":
        i = 2
        while i + 9 < len(data):
            if data[i] != 0xFF:
                i += 1
                continue
            marker = data[i + 1]
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
                i += 2
                continue
            seg = int.from_bytes(data[i + 2 : i + 4], "big")
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                h = int.from_bytes(data[i + 5 : i + 7], "big")
                w = int.from_bytes(data[i + 7 : i + 9], "big")
                return w, h
            i += 2 + seg
    return None


def decode_image(data: bytes, name: str = "<bytes>") -> np.ndarray:
    """Decode encoded image bytes to RGB uint8, refusing empty, oversized, corrupt and non-image data."""
    import cv2  # local: keeps `import studio.imageio` cheap for tools that only hash

    if not data:
        raise ImageError(f"{name}: the file is empty")
    if len(data) > MAX_FILE_BYTES:
        raise ImageError(
            f"{name}: the file is {len(data) / 1e6:.1f} MB; the limit is {MAX_FILE_BYTES / 1e6:.0f} MB"
        )
    size = _header_size(data)
    if size is not None and size[0] * size[1] > MAX_PIXELS:
        raise ImageError(
            f"{name}: {size[0]}×{size[1]} pixels is over the limit of {MAX_PIXELS:,} (a decompression bomb?)"
        )
    arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if arr is None:
        raise ImageError(
            f"{name}: not a readable image (corrupt, truncated, or not an image format OpenCV knows)"
        )
    if arr.shape[0] * arr.shape[1] > MAX_PIXELS:
        raise ImageError(f"{name}: {arr.shape[1]}×{arr.shape[0]} pixels is over the limit of {MAX_PIXELS:,}")
    return np.ascontiguousarray(arr[:, :, ::-1])


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read and decode an image file to RGB uint8; ImageError names the file when it cannot be used."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise ImageError(f"{path}: cannot be read ({err.strerror or err})") from err
    return decode_image(data, name=str(path))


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
