"""The Label tab's large image, ready before it is asked for.

A label key moves the cursor to the next image, and reading, resizing and JPEG-encoding that image (a photo of a few
megapixels → 1024 px) was the largest share of a key's server time. `BigImages` keeps the last few encoded images
(keyed by the file's path, size and modification time, so a replaced file is read afresh) and encodes the image
after the cursor in a background thread while the person looks at this one: the next key finds it done.
"""

from __future__ import annotations

import html
import os
import queue
import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np

from studio.app import grid as g
from studio.imageio import ImageError, read_image

BIG = 1024  # px, the current image's longer side as sent; the page scales it to the panel's width
#: The big image fills the panel's width, and at most this share of the window's height.
BIG_HEIGHT = "68vh"
KEPT = 24  # encoded images kept (about 100 kB each)
QUALITY = 88


def fit(rgb: np.ndarray, side: int) -> np.ndarray:
    """At most `side` px on the longer side; a smaller picture is sent as it is (the page scales it up: sent
    enlarged it was several times the bytes to send and decode for the same pixels)."""
    import cv2

    h, w = rgb.shape[:2]
    scale = side / max(h, w)
    if scale >= 1:
        return rgb
    return cv2.resize(rgb, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)


def big_image_html(file: str, uri: str, width: int, height: int) -> str:
    """The current image, its box sized before it decodes (`aspect-ratio`): on a busy machine the picture draws
    late, and a box of no height would let the buttons below jump up under the pointer, so a click meant for the
    page lands on a label button instead."""
    return (
        f'<img data-studio-big="{html.escape(file, quote=True)}" src="{uri}" alt="" width="{width}" '
        f'height="{height}" style="display:block;width:100%;height:auto;aspect-ratio:{width}/{height};'
        f'max-height:{BIG_HEIGHT};object-fit:contain;margin:0 auto">'
    )


def _key(path: Path) -> tuple[str, int, int]:
    st = os.stat(path)
    return str(path), st.st_size, st.st_mtime_ns


class BigImages:
    """Encoded large images: `get` (now), `prefetch` (soon, in the background). Thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: OrderedDict[tuple[str, int, int], tuple[str, int, int]] = OrderedDict()
        self._todo: queue.SimpleQueue[Path] = queue.SimpleQueue()
        self._worker: threading.Thread | None = None
        self.encoded = 0  # how many were encoded (tests read it: a prefetched image is not encoded twice)

    def get(self, path: Path) -> tuple[str, int, int]:
        """(data URI, width, height) of the image at `path`; ImageError (or OSError) when it cannot be read."""
        key = _key(path)
        with self._lock:
            hit = self._items.get(key)
            if hit is not None:
                self._items.move_to_end(key)
                return hit
        fitted = fit(read_image(path), BIG)
        made = (g.data_uri(fitted, quality=QUALITY), fitted.shape[1], fitted.shape[0])
        with self._lock:
            self.encoded += 1
            self._items[key] = made
            while len(self._items) > KEPT:
                self._items.popitem(last=False)
        return made

    def prefetch(self, path: Path) -> None:
        """Encode `path` soon, off the caller's thread (errors are left for `get` to report)."""
        self._todo.put(path)
        if self._worker is None:
            self._worker = threading.Thread(target=self._work, name="studio-big-image", daemon=True)
            self._worker.start()

    def _work(self) -> None:
        while True:
            path = self._todo.get()
            try:
                self.get(path)
            except (ImageError, OSError, ValueError):
                pass  # shown (with its reason) when the cursor gets there
