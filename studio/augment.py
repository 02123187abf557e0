"""RGBShift as in the paper: N_rand noisy copies per image, one offset per channel, seeded by the image itself.

Per copy, each of R, G and B gets one offset drawn uniformly from [−max_shift, max_shift] on the 0..1 scale (the
whole channel moves, not each pixel), then values are clipped to [0, 1]; the model's own preprocessing comes
after (studio.models) — or, in the resize-first orders, before (see ORDERS). The offsets come from a generator
seeded with the image's content hash, so the same image gets the same copies in tuning, in the cache and at
prediction on the robot. Copy k does not depend on n_rand: asking for more copies only appends new ones.
"""

from __future__ import annotations

import hashlib

import numpy as np

#: bump if the way offsets are drawn ever changes: it is part of every cache key built on the copies
AUGMENT_VERSION = 1
N_RAND = 5
MAX_SHIFT = 0.1

#: The augmentation orders. shift-then-resize (the paper's, and every recognizer exported before schema 3):
#: shift the full decoded image in float, then the model's resize in torch. resize-then-shift: the model's
#: geometric preprocessing once on the uint8 image (OpenCV), then the copies of the small image, seeded by the
#: small image's hash — a per-channel shift commutes with a linear resize except where clipping bites, and the
#: robot no longer shifts and resizes N_rand full frames. reduce-resize-then-shift: the same, with the frame first
#: halved (2×2 block means, OpenCV's vectorised path) while it stays no smaller than the resize's target, and the
#: rest of the resize — now under 2× — bilinear: the fractional area resize, the runtime's costliest step (scalar
#: code over every frame pixel), is gone. Other pixels than resize-then-shift's, so other scores and cache keys: the
#: order of new projects (studio.project.create); projects and recognizers of the other orders predict as ever.
SHIFT_FIRST = "shift-then-resize"
RESIZE_FIRST = "resize-then-shift"
REDUCE_FIRST = "reduce-resize-then-shift"
ORDERS = (SHIFT_FIRST, RESIZE_FIRST, REDUCE_FIRST)
#: the orders whose copies are made from the once-resized uint8 image (studio.models.preprocess.resize_first_inputs)
RESIZE_ORDERS = (RESIZE_FIRST, REDUCE_FIRST)


def resizes_first(order: str) -> bool:
    """True for the orders that resize the uint8 image once and shift its small copies (no torch preprocessing)."""
    return order in RESIZE_ORDERS


def shift_offsets(seed_key: str, n_rand: int = N_RAND, max_shift: float = MAX_SHIFT) -> np.ndarray:
    """The (n_rand, 3) per-channel offsets for an image identified by `seed_key` (its content hash)."""
    if n_rand < 1:
        raise ValueError(f"n_rand must be at least 1, got {n_rand}")
    if not 0 <= max_shift <= 1:
        raise ValueError(f"max_shift must lie in [0, 1] (a share of the 0..1 RGB range), got {max_shift}")
    digest = hashlib.sha256(f"rgbshift-v{AUGMENT_VERSION}|{seed_key}".encode()).digest()
    rng = np.random.default_rng(int.from_bytes(digest[:16], "little"))
    # Row k is drawn k-th whatever n_rand is, so asking for more copies keeps the first ones.
    unit = rng.random((n_rand, 3))
    return (unit * 2.0 - 1.0) * max_shift


def apply_shift(rgb_uint8: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """One copy: uint8 RGB → float32 in [0, 1], plus one offset per channel, clipped."""
    rgb = _check_rgb(rgb_uint8)
    out = rgb.astype(np.float32) * np.float32(1.0 / 255.0)
    out += np.asarray(offset, dtype=np.float32).reshape(1, 1, 3)
    np.clip(out, 0.0, 1.0, out=out)
    return out


def rgb_shift_copies(
    rgb_uint8: np.ndarray, n_rand: int = N_RAND, max_shift: float = MAX_SHIFT, seed_key: str | None = None
) -> list[np.ndarray]:
    """The n_rand RGB-shifted float32 copies of an H×W×3 uint8 RGB image; seed_key defaults to its content hash."""
    rgb = _check_rgb(rgb_uint8)
    if seed_key is None:
        from studio.imageio import content_hash

        seed_key = content_hash(rgb)
    return [apply_shift(rgb, off) for off in shift_offsets(seed_key, n_rand, max_shift)]


def shifted_stack(rgb_uint8: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(n, H, W, 3) float32 copies, bit-identical to apply_shift per offset but all at once: the same float32
    operations in the same order, on rows of W×3 values so the per-channel offset broadcasts along contiguous
    memory."""
    rgb = _check_rgb(rgb_uint8)
    h, w, _ = rgb.shape
    offsets = np.asarray(offsets, dtype=np.float32).reshape(-1, 3)
    x = rgb.astype(np.float32).reshape(h, w * 3)
    x *= np.float32(1.0 / 255.0)
    out = x[None] + np.tile(offsets, (1, w))[:, None, :]  # (n, h, w*3)
    np.minimum(out, np.float32(1.0), out=out)
    np.maximum(out, np.float32(0.0), out=out)
    return out.reshape(len(offsets), h, w, 3)


def shifted_stack_chw(rgb_uint8: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(n, 3, H, W) float32 copies, channel first as a model takes them: the same values as shifted_stack, with
    the one transpose done on the uint8 image (a transpose of the float copies costs more than everything else)."""
    rgb = _check_rgb(rgb_uint8)
    chw = np.ascontiguousarray(rgb.transpose(2, 0, 1)).astype(np.float32)
    chw *= np.float32(1.0 / 255.0)
    out = chw[None] + np.asarray(offsets, dtype=np.float32).reshape(-1, 3)[:, :, None, None]
    np.minimum(out, np.float32(1.0), out=out)
    np.maximum(out, np.float32(0.0), out=out)
    return out


def copy_settings(max_shift: float = MAX_SHIFT, order: str = SHIFT_FIRST) -> str:
    """What besides the image and the copy index decides a copy's pixels: part of the score cache keys.

    The shift-first string is the one every cache was built with before the orders existed, so those entries
    stay valid; the resize-first copies are other pixels and get other keys.
    """
    check_order(order)
    base = f"rgbshift-v{AUGMENT_VERSION}-{max_shift:g}"
    return base if order == SHIFT_FIRST else f"{base}-{order}"


def check_order(order: str) -> str:
    if order not in ORDERS:
        raise ValueError(f"unknown augmentation order {order!r}; expected one of {', '.join(ORDERS)}")
    return order


def _check_rgb(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"expected an H×W×3 RGB image, got shape {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise ValueError(f"expected uint8 RGB (0..255), got {rgb.dtype}; read images with studio.imageio")
    return rgb
