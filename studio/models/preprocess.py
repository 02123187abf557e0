"""The model's own image preprocessing, in one of the augmentation orders (studio.augment.ORDERS).

shift-then-resize: in torch on float RGB, so RGB-shifted copies are never re-quantised (`one`, `batch`).
resize-then-shift: the geometry once on the decoded uint8 image in OpenCV, pinned to INTER_AREA when shrinking and
INTER_CUBIC when enlarging (`geometry_uint8`), then the shifted copies of the small image normalised in numpy
(`normalise`); no torch, so the ONNX runtime path shares it (`resize_first_inputs`). reduce-resize-then-shift: the
same, after exact halvings of the frame (`halvings`) and with bilinear for what remains under 2×, which OpenCV
does in a tenth of the fractional area resize's time.

One implementation for every backend, configured from the library's settings (open_clip's preprocess_cfg, a
transformers preprocessor_config.json), so `contract()` describes what is really applied, not what a library
would have done with a PIL image.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from studio.augment import REDUCE_FIRST, RESIZE_FIRST, check_order, resizes_first

_PIL_RESAMPLE = {0: "nearest", 1: "lanczos", 2: "bilinear", 3: "bicubic", 4: "box", 5: "hamming"}


@dataclass(frozen=True)
class ImagePreprocess:
    """resize_mode: "shortest" (short side to size, then centre crop), "squash" (straight to size, no crop),
    or "longest" (long side to size, then pad the short one with `fill`)."""

    height: int
    width: int
    resize_mode: str
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    interpolation: str = "bicubic"
    fill: float = 0.0
    #: for "shortest": the short side before the crop (None: the crop size, as open_clip does)
    short_side: int | None = None

    def __post_init__(self):
        if self.resize_mode not in ("shortest", "squash", "longest"):
            raise ValueError(f"unknown resize mode {self.resize_mode!r}")
        if self.interpolation not in ("bicubic", "bilinear", "nearest"):
            # lanczos/box/hamming exist only in PIL; bicubic is the closest torch has.
            object.__setattr__(self, "interpolation", "bicubic")

    def contract(self, order: str | None = None) -> dict:
        """What is applied, as the recognizer JSON records it. order None: the shift-first contract without an
        'order' key (the layout before schema 3, and part of the score cache identity, which must not move)."""
        if order is not None and resizes_first(order):
            d = asdict(self)
            d["mean"] = list(self.mean)
            d["std"] = list(self.std)
            reduced = order == REDUCE_FIRST
            d.update(
                order=order,
                colour_order="RGB",
                input=(
                    "uint8 H×W×3 RGB, halved while it stays no smaller than the target, resized once, then "
                    "RGBShift of the small image (seeded by its hash)"
                    if reduced
                    else "uint8 H×W×3 RGB, resized once, then RGBShift of the small image (seeded by its hash)"
                ),
                crop="center"
                if self.resize_mode == "shortest"
                else ("pad" if self.resize_mode == "longest" else "none"),
                model_interpolation=self.interpolation,
                interpolation=REDUCE_FIRST_INTERPOLATION if reduced else RESIZE_FIRST_INTERPOLATION,
                library="opencv cv2.resize, numpy",
            )
            return d
        d = self._legacy_contract()
        if order is not None:
            check_order(order)
            d["order"] = order
        return d

    def _legacy_contract(self) -> dict:
        d = asdict(self)
        d["mean"] = list(self.mean)
        d["std"] = list(self.std)
        d.update(
            colour_order="RGB",
            input="float32 H×W×3 in [0, 1], after RGBShift",
            crop="center"
            if self.resize_mode == "shortest"
            else ("pad" if self.resize_mode == "longest" else "none"),
            antialias=self.interpolation != "nearest",
            clamp_after_resize=[0.0, 1.0],
            library="torch.nn.functional.interpolate",
        )
        return d

    def _resize(self, t, size_hw):
        import torch.nn.functional as F

        kwargs = {"mode": self.interpolation}
        if self.interpolation != "nearest":
            kwargs.update(align_corners=False, antialias=True)
        return F.interpolate(t, size=size_hw, **kwargs).clamp_(0.0, 1.0)

    def one(self, img: np.ndarray):
        """A (3, height, width) normalised float32 tensor from one H×W×3 float image."""
        import torch

        t = torch.from_numpy(np.ascontiguousarray(img, dtype=np.float32)).permute(2, 0, 1).unsqueeze(0)
        h, w = t.shape[-2:]
        if self.resize_mode == "squash":
            t = self._resize(t, (self.height, self.width))
        elif self.resize_mode == "shortest":
            target = self.short_side or min(self.height, self.width)
            if h <= w:
                size = (target, max(1, int(target * w / h)))
            else:
                size = (max(1, int(target * h / w)), target)
            t = self._resize(t, size)
            t = _center_crop_or_pad(t, self.height, self.width, self.fill)
        else:  # longest
            scale = max(self.height, self.width) / max(h, w)
            t = self._resize(t, (max(1, round(h * scale)), max(1, round(w * scale))))
            t = _center_crop_or_pad(t, self.height, self.width, self.fill)
        mean = torch.tensor(self.mean, dtype=torch.float32).view(1, 3, 1, 1)
        std = torch.tensor(self.std, dtype=torch.float32).view(1, 3, 1, 1)
        return ((t - mean) / std)[0]

    def batch(self, images: Sequence[np.ndarray]):
        import torch

        return torch.stack([self.one(img) for img in images])

    # -- the resize-first orders (no torch) ----------------------------------------------------------------------
    def geometry_uint8(self, rgb: np.ndarray, order: str = RESIZE_FIRST) -> np.ndarray:
        """The model's resize and crop/pad, once, on a uint8 H×W×3 image → uint8 (height, width, 3); in the
        reduce-resize-then-shift order the frame is first halved `halvings` times. The sizes are those of the full
        frame either way, so the crop and the aspect ratio never depend on the halvings."""
        h, w = rgb.shape[:2]
        if self.resize_mode == "squash":
            size = (self.height, self.width)
        elif self.resize_mode == "shortest":
            target = self.short_side or min(self.height, self.width)
            size = (target, max(1, int(target * w / h))) if h <= w else (max(1, int(target * h / w)), target)
        else:  # longest
            scale = max(self.height, self.width) / max(h, w)
            size = (max(1, round(h * scale)), max(1, round(w * scale)))
        if order == REDUCE_FIRST:
            small = _cv_resize_after_halvings(_halve(rgb, halvings(h, w, *size)), *size)
        else:
            small = _cv_resize(rgb, *size)
        if self.resize_mode == "squash":
            return small
        return _np_crop_or_pad(small, self.height, self.width, int(round(self.fill * 255.0)))

    def normalise(self, copies: np.ndarray) -> np.ndarray:
        """(n, 3, H, W) float32 copies in [0, 1] → the model input, (x − mean) / std, in place."""
        copies -= np.asarray(self.mean, np.float32)[:, None, None]
        copies *= (np.float32(1.0) / np.asarray(self.std, np.float32))[:, None, None]
        return copies


#: the interpolation the resize-first order pins (the recognizer JSON records it under preprocess.interpolation)
RESIZE_FIRST_INTERPOLATION = "area-to-shrink-cubic-to-enlarge"
#: the reduce-resize-then-shift order's: exact halvings (2×2 block means), then the rest of the resize
REDUCE_FIRST_INTERPOLATION = "area-halvings-then-linear-to-shrink-under-2x-area-above-cubic-to-enlarge"


def halvings(h: int, w: int, height: int, width: int) -> int:
    """How many times an h×w frame is halved before the resize to height×width: while both sides are even and
    their halves no smaller than the target. A 640×480 frame: once for 298×224 (ViT-B-32), three times for 42×32.
    Each halving is OpenCV's area average over 2×2 blocks, its vectorised path (0.09 ms for 640×480 here), where
    an area resize by a fractional factor runs scalar code over every frame pixel (1.8 ms to 298×224)."""
    n = 0
    while h % 2 == 0 and w % 2 == 0 and h // 2 >= max(1, height) and w // 2 >= max(1, width):
        h, w, n = h // 2, w // 2, n + 1
    return n


def _halve(rgb: np.ndarray, times: int) -> np.ndarray:
    import cv2

    for _ in range(times):
        h, w = rgb.shape[:2]
        rgb = cv2.resize(np.ascontiguousarray(rgb), (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    return rgb


def _cv_resize_after_halvings(rgb: np.ndarray, height: int, width: int) -> np.ndarray:
    """The rest of the resize once the halvings are done: it shrinks by less than 2× unless a side was odd, so
    bilinear (vectorised) is enough there; area averaging where it still shrinks by 2× or more; cubic to enlarge."""
    import cv2

    h, w = rgb.shape[:2]
    if (h, w) == (height, width):
        return np.ascontiguousarray(rgb)
    if height * width < h * w:
        interp = cv2.INTER_AREA if (h >= 2 * height or w >= 2 * width) else cv2.INTER_LINEAR
    else:
        interp = cv2.INTER_CUBIC
    return cv2.resize(np.ascontiguousarray(rgb), (width, height), interpolation=interp)


def _cv_resize(rgb: np.ndarray, height: int, width: int) -> np.ndarray:
    import cv2

    h, w = rgb.shape[:2]
    if (h, w) == (height, width):
        return np.ascontiguousarray(rgb)
    # area averaging when shrinking (no aliasing, as antialias=True does in torch); cubic when enlarging
    interp = cv2.INTER_AREA if height * width < h * w else cv2.INTER_CUBIC
    return cv2.resize(np.ascontiguousarray(rgb), (width, height), interpolation=interp)


def _np_crop_or_pad(img: np.ndarray, height: int, width: int, fill: int) -> np.ndarray:
    h, w = img.shape[:2]
    if h < height or w < width:
        ph, pw = max(0, height - h), max(0, width - w)
        img = np.pad(
            img, ((ph // 2, ph - ph // 2), (pw // 2, pw - pw // 2), (0, 0)), constant_values=np.uint8(fill)
        )
        h, w = img.shape[:2]
    top = int(round((h - height) / 2.0))
    left = int(round((w - width) / 2.0))
    return np.ascontiguousarray(img[top : top + height, left : left + width])


def resize_first_inputs(
    pre: ImagePreprocess,
    images: Sequence[np.ndarray],
    n_rand: int,
    max_shift: float,
    order: str = RESIZE_FIRST,
) -> np.ndarray:
    """The model inputs of a resize-first order (studio.augment.RESIZE_ORDERS): (len(images) · n_rand, 3, H, W)
    float32, copies of an image together. Scoring and the runtime (torch or onnxruntime) both call this, so parity
    is exact."""
    from studio.augment import shift_offsets, shifted_stack_chw
    from studio.imageio import content_hash

    if not images:
        return np.zeros((0, 3, pre.height, pre.width), np.float32)
    if not resizes_first(order):
        raise ValueError(f"resize_first_inputs is for the resize-first orders, not {order!r}")
    out = []
    for rgb in images:
        small = pre.geometry_uint8(rgb, order)
        offsets = shift_offsets(content_hash(small), n_rand, max_shift)
        out.append(pre.normalise(shifted_stack_chw(small, offsets)))
    return np.concatenate(out) if len(out) > 1 else out[0]


def from_contract(contract: dict) -> ImagePreprocess:
    """The ImagePreprocess a recognizer's 'preprocess' contract describes (for backends without the library's
    config at hand, e.g. an ONNX image tower)."""
    interp = contract.get("model_interpolation", contract.get("interpolation", "bicubic"))
    return ImagePreprocess(
        height=int(contract["height"]),
        width=int(contract["width"]),
        resize_mode=str(contract["resize_mode"]),
        mean=tuple(float(x) for x in contract["mean"]),
        std=tuple(float(x) for x in contract["std"]),
        interpolation=str(interp),
        fill=float(contract.get("fill", 0.0)),
        short_side=None if contract.get("short_side") is None else int(contract["short_side"]),
    )


def _center_crop_or_pad(t, height: int, width: int, fill: float):
    import torch.nn.functional as F

    h, w = t.shape[-2:]
    if h < height or w < width:
        ph, pw = max(0, height - h), max(0, width - w)
        t = F.pad(t, (pw // 2, pw - pw // 2, ph // 2, ph - ph // 2), value=fill)
        h, w = t.shape[-2:]
    top = int(round((h - height) / 2.0))
    left = int(round((w - width) / 2.0))
    return t[..., top : top + height, left : left + width]


def from_openclip_cfg(cfg: dict) -> ImagePreprocess:
    """From open_clip's `model.visual.preprocess_cfg` (size, mean, std, interpolation, resize_mode, fill_color)."""
    size = cfg.get("size", 224)
    h, w = (size, size) if isinstance(size, int) else tuple(size)
    return ImagePreprocess(
        height=int(h),
        width=int(w),
        resize_mode=cfg.get("resize_mode", "shortest"),
        mean=tuple(float(x) for x in cfg["mean"]),
        std=tuple(float(x) for x in cfg["std"]),
        interpolation=cfg.get("interpolation", "bicubic"),
        fill=float(cfg.get("fill_color", 0)) / 255.0,
    )


def from_hf_config(cfg: dict) -> ImagePreprocess:
    """From a transformers preprocessor_config.json (CLIP: shortest edge + centre crop; BLIP: a fixed size)."""
    size = cfg.get("size", 224)
    crop = cfg.get("crop_size")
    do_crop = bool(cfg.get("do_center_crop", False)) and crop is not None
    short_side = None
    if do_crop:
        ch, cw = _hw(crop)
        mode = "shortest"
        if isinstance(size, dict) and "shortest_edge" in size:
            short_side = int(size["shortest_edge"])
        elif isinstance(size, int):
            short_side = size
    else:
        if isinstance(size, dict) and "shortest_edge" in size:
            s = int(size["shortest_edge"])
            ch, cw, mode = s, s, "shortest"
        else:
            ch, cw = _hw(size)
            mode = "squash"
    resample = cfg.get("resample", 3)
    interp = _PIL_RESAMPLE.get(resample, resample) if isinstance(resample, int) else str(resample)
    mean = cfg.get("image_mean", [0.5, 0.5, 0.5])
    std = cfg.get("image_std", [0.5, 0.5, 0.5])
    if not cfg.get("do_normalize", True):
        mean, std = [0.0, 0.0, 0.0], [1.0, 1.0, 1.0]
    return ImagePreprocess(
        height=ch,
        width=cw,
        resize_mode=mode,
        mean=tuple(float(x) for x in mean),
        std=tuple(float(x) for x in std),
        interpolation=interp,
        short_side=short_side,
    )


def _hw(size) -> tuple[int, int]:
    if isinstance(size, int):
        return size, size
    if isinstance(size, dict):
        if "height" in size:
            return int(size["height"]), int(size["width"])
        if "shortest_edge" in size:
            return int(size["shortest_edge"]), int(size["shortest_edge"])
    if isinstance(size, (list, tuple)):
        return int(size[0]), int(size[1])
    raise ValueError(f"cannot read an image size from {size!r}")
