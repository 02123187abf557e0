"""The reduce-resize-then-shift order (studio.augment.REDUCE_FIRST): the frame halved by exact 2×2 block means while
it stays no smaller than the resize's target, the rest of the resize bilinear under 2× — the runtime's resize at a
tenth of the fractional area resize's cost (`python -m studio.bench.light`), written down so a re-implementation on
a robot gives the same pixels. New projects get it; projects and recognizers of the other orders are untouched."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from studio.augment import REDUCE_FIRST, RESIZE_FIRST, SHIFT_FIRST, resizes_first
from studio.models.preprocess import (
    REDUCE_FIRST_INTERPOLATION,
    ImagePreprocess,
    from_contract,
    halvings,
    resize_first_inputs,
)
from studio.project import ProjectError, create_project, load_project
from studio.project.format import DEFAULT_SETTINGS
from tests.fixtures_models import random_images

VIT_B_32 = ImagePreprocess(
    224, 224, "shortest", (0.48145466, 0.4578275, 0.40821073), (0.26862954, 0.26130258, 0.27577711), "bicubic"
)


@pytest.mark.parametrize(
    ("h", "w", "height", "width", "want"),
    [
        (480, 640, 224, 298, 1),  # ViT-B-32's short side 224 of a VGA frame
        (480, 640, 32, 42, 3),  # tiny:itr's 32: 480 → 240 → 120 → 60, never below the target
        (480, 640, 240, 320, 1),  # exactly half: one halving, nothing left to resize
        (481, 641, 224, 298, 0),  # odd sides: no exact halving
        (100, 100, 224, 224, 0),  # enlarging
        (1080, 1920, 224, 398, 2),  # 1080 → 540 → 270; 135 would be below 224
    ],
)
def test_a_frame_is_halved_while_it_stays_no_smaller_than_the_target(h, w, height, width, want):
    assert halvings(h, w, height, width) == want


def _block_means(img: np.ndarray) -> np.ndarray:
    """2×2 block means rounded half up, as written in the contract (independent of OpenCV)."""
    x = img.astype(np.int32)
    s = x[0::2, 0::2] + x[1::2, 0::2] + x[0::2, 1::2] + x[1::2, 1::2]
    return ((s + 2) // 4).astype(np.uint8)


def test_the_geometry_is_exact_halvings_then_bilinear_then_the_crop():
    frame = random_images(1, seed=11, size=(480, 640))[0]
    got = VIT_B_32.geometry_uint8(frame, REDUCE_FIRST)
    half = _block_means(frame)  # 240×320, still ≥ 224×298
    want = cv2.resize(half, (298, 224), interpolation=cv2.INTER_LINEAR)[:, 37:261]
    assert got.shape == (224, 224, 3) and got.dtype == np.uint8
    np.testing.assert_array_equal(got, want)
    # tiny:itr's 32×32 from the same frame: three halvings to 60×80, then bilinear to 32×42, centre crop
    tiny = ImagePreprocess(32, 32, "shortest", (0.5,) * 3, (0.5,) * 3)
    h3 = _block_means(_block_means(_block_means(frame)))
    want = cv2.resize(h3, (42, 32), interpolation=cv2.INTER_LINEAR)[:, 5:37]
    np.testing.assert_array_equal(tiny.geometry_uint8(frame, REDUCE_FIRST), want)


def test_an_odd_frame_is_not_halved_and_still_gets_area_averaging_where_it_shrinks_by_2x_or_more():
    frame = random_images(1, seed=12, size=(481, 641))[0]
    got = VIT_B_32.geometry_uint8(frame, REDUCE_FIRST)
    want = cv2.resize(frame, (298, 224), interpolation=cv2.INTER_AREA)[:, 37:261]  # 481 / 224 ≥ 2: area
    np.testing.assert_array_equal(got, want)
    small = random_images(1, seed=13, size=(100, 100))[0]  # enlarged: cubic, as resize-then-shift
    np.testing.assert_array_equal(
        VIT_B_32.geometry_uint8(small, REDUCE_FIRST), VIT_B_32.geometry_uint8(small)
    )


def test_the_halved_pixels_differ_from_resize_then_shift_and_only_the_new_order_gets_them():
    frame = random_images(1, seed=14, size=(480, 640))[0]
    old = VIT_B_32.geometry_uint8(frame)  # the default stays resize-then-shift's geometry
    assert np.array_equal(old, VIT_B_32.geometry_uint8(frame, RESIZE_FIRST))
    assert not np.array_equal(old, VIT_B_32.geometry_uint8(frame, REDUCE_FIRST))
    a = resize_first_inputs(VIT_B_32, [frame], 2, 0.1, RESIZE_FIRST)
    b = resize_first_inputs(VIT_B_32, [frame], 2, 0.1, REDUCE_FIRST)
    assert a.shape == b.shape == (2, 3, 224, 224) and np.abs(a - b).max() > 0.01
    with pytest.raises(ValueError, match="resize-first orders, not 'shift-then-resize'"):
        resize_first_inputs(VIT_B_32, [frame], 2, 0.1, SHIFT_FIRST)


def test_the_contract_names_the_order_and_its_interpolation_and_rebuilds_the_same_preprocessing():
    c = VIT_B_32.contract(REDUCE_FIRST)
    assert c["order"] == REDUCE_FIRST and c["interpolation"] == REDUCE_FIRST_INTERPOLATION
    assert c["model_interpolation"] == "bicubic" and "halved" in c["input"]
    assert VIT_B_32.contract(RESIZE_FIRST)["interpolation"] == "area-to-shrink-cubic-to-enlarge"
    assert from_contract(c) == VIT_B_32 and resizes_first(REDUCE_FIRST) and not resizes_first(SHIFT_FIRST)


def test_a_new_project_gets_the_halving_order_and_an_old_file_keeps_its_own(tmp_path):
    new = create_project(tmp_path / "new", template="room", model="tiny:itr")
    assert load_project(new.root).settings["augment_order"] == REDUCE_FIRST
    # a project file written without the field (before it existed) is read in resize-then-shift, as it was tuned
    assert DEFAULT_SETTINGS["augment_order"] == RESIZE_FIRST
    import json

    path = new.root / "project.json"
    doc = json.loads(path.read_text())
    del doc["settings"]["augment_order"]
    path.write_text(json.dumps(doc))
    assert load_project(new.root).settings["augment_order"] == RESIZE_FIRST
    doc["settings"]["augment_order"] = "halve-then-guess"
    path.write_text(json.dumps(doc))
    with pytest.raises(ProjectError, match="augment_order must be one of .*'reduce-resize-then-shift'"):
        load_project(new.root)


def test_a_new_continuous_project_gets_the_halving_order(tmp_path):
    from studio.project.clips import create_clips_project, load_clips_project

    p = create_clips_project(tmp_path / "kettle", start="cold", end="boiling", model="tiny:itr")
    assert load_clips_project(p.root).settings["augment_order"] == REDUCE_FIRST
