"""The model's own image preprocessing, done in torch on float RGB so RGB-shifted copies are never re-quantised.

One implementation for every backend, configured from the library's settings (open_clip's preprocess_cfg, a
transformers preprocessor_config.json), so `contract()` describes what is really applied, not what a library
would have done with a PIL image.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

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

    def contract(self) -> dict:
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
