import numpy as np
import pytest

from studio.augment import apply_shift, copy_settings, rgb_shift_copies, shift_offsets
from studio.imageio import content_hash


def _image(seed=0, shape=(20, 30, 3), low=60, high=190):
    return np.random.default_rng(seed).integers(low, high, size=shape).astype(np.uint8)


def test_one_offset_per_channel_not_per_pixel():
    img = _image()  # values well inside 0..255, so ±0.1 never clips
    copies = rgb_shift_copies(img, n_rand=5)
    assert len(copies) == 5
    for c in copies:
        assert c.dtype == np.float32 and c.shape == img.shape
        delta = c - img.astype(np.float32) / 255.0
        per_channel = delta.reshape(-1, 3)
        assert np.allclose(per_channel, per_channel[0], atol=1e-6)  # the same offset at every pixel
        assert np.all(np.abs(per_channel[0]) <= 0.1 + 1e-6)
    offsets = shift_offsets(content_hash(img), 5)
    assert offsets.shape == (5, 3)
    assert len({tuple(np.round(o, 6)) for o in offsets}) == 5  # each copy its own offsets
    assert not np.allclose(offsets[:, 0], offsets[:, 1])  # channels drawn separately


def test_clipped_to_unit_range():
    white = np.full((4, 4, 3), 255, np.uint8)
    black = np.zeros((4, 4, 3), np.uint8)
    up = apply_shift(white, np.array([0.05, -0.05, 0.1]))
    assert np.allclose(up[..., 0], 1.0) and np.allclose(up[..., 1], 0.95) and np.allclose(up[..., 2], 1.0)
    down = apply_shift(black, np.array([-0.1, 0.02, 0.0]))
    assert np.allclose(down[..., 0], 0.0) and np.allclose(down[..., 1], 0.02)
    for c in rgb_shift_copies(white, 5) + rgb_shift_copies(black, 5):
        assert c.min() >= 0.0 and c.max() <= 1.0


def test_seeded_by_content_hash():
    img = _image(1)
    same_pixels = img.copy()
    a, b = rgb_shift_copies(img), rgb_shift_copies(same_pixels)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    explicit = rgb_shift_copies(img, seed_key=content_hash(img))
    assert all(np.array_equal(x, y) for x, y in zip(a, explicit, strict=True))
    other = _image(2)
    assert not np.allclose(shift_offsets(content_hash(img)), shift_offsets(content_hash(other)))


def test_copy_k_does_not_depend_on_n_rand():
    key = content_hash(_image(3))
    assert np.array_equal(shift_offsets(key, 3), shift_offsets(key, 8)[:3])


def test_offsets_uniform_over_the_range():
    offs = np.concatenate([shift_offsets(f"image-{i}", 5) for i in range(400)]).ravel()
    assert offs.min() >= -0.1 and offs.max() <= 0.1
    assert offs.min() < -0.098 and offs.max() > 0.098
    assert abs(offs.mean()) < 0.005
    hist, _ = np.histogram(offs, bins=4, range=(-0.1, 0.1))
    assert hist.min() > 0.8 * hist.mean()  # flat, not bell-shaped


def test_max_shift_scales_and_is_in_the_settings():
    key = "x"
    assert np.allclose(shift_offsets(key, 5, 0.05), shift_offsets(key, 5, 0.1) / 2)
    assert copy_settings(0.1) != copy_settings(0.05)


@pytest.mark.parametrize(
    "bad, message",
    [
        (np.zeros((4, 4), np.uint8), "H×W×3"),
        (np.zeros((4, 4, 4), np.uint8), "H×W×3"),
        (np.zeros((4, 4, 3), np.float32), "uint8"),
    ],
)
def test_bad_input(bad, message):
    with pytest.raises(ValueError, match=message):
        rgb_shift_copies(bad)


def test_bad_settings():
    with pytest.raises(ValueError, match="n_rand"):
        shift_offsets("x", 0)
    with pytest.raises(ValueError, match="max_shift"):
        shift_offsets("x", 5, 1.5)
