"""The Label tab's large image (studio.app.big_image): encoded once, ahead of the cursor, never enlarged."""

from __future__ import annotations

import base64
import os
import time

import numpy as np

from studio.app.big_image import BIG, BigImages, big_image_html, fit
from studio.imageio import decode_image, encode_png


def _jpeg_size(uri: str) -> tuple[int, int]:
    rgb = decode_image(base64.b64decode(uri.split(",", 1)[1]))
    return rgb.shape[1], rgb.shape[0]


def test_a_prefetched_image_is_not_encoded_again_and_a_replaced_file_is(tmp_path):
    path = tmp_path / "a.png"
    path.write_bytes(encode_png(np.full((30, 40, 3), 90, np.uint8)))
    big = BigImages()
    big.prefetch(path)
    deadline = time.monotonic() + 30
    while big.encoded == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert big.encoded == 1
    uri, w, h = big.get(path)
    assert big.encoded == 1 and (w, h) == (40, 30) == _jpeg_size(uri)
    path.write_bytes(encode_png(np.full((60, 80, 3), 10, np.uint8)))  # the file replaced: read afresh
    os.utime(path, ns=(time.time_ns(), time.time_ns() + 10**9))
    assert big.get(path)[1:] == (80, 60) and big.encoded == 2


def test_a_small_picture_is_not_enlarged_and_a_large_one_fits():
    assert fit(np.zeros((240, 320, 3), np.uint8), BIG).shape == (240, 320, 3)
    assert fit(np.zeros((2000, 3000, 3), np.uint8), BIG).shape == (683, 1024, 3)


def test_the_box_is_sized_before_the_picture_decodes():
    tag = big_image_html('a"b.png', "data:,", 320, 240)
    assert 'width="320" height="240"' in tag and "aspect-ratio:320/240" in tag and "a&quot;b.png" in tag
