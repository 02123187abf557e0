"""`studio export --onnx --int8`: the recognizer's image tower quantized to int8, measured against fp32 on the
project's own labelled images before it is shipped.

The figures: the largest |Δp| between the int8 and the fp32 tower's predictions (|Δscore| where the recognizer has
no calibration, so no p), and the verdict agreement, the share of images whose state (unsure included) is the
same. Below MIN_AGREEMENT the export is refused with the figures (Int8Refused) and the fp32 tower stays the one
the recognizer names. Otherwise the recognizer's `onnx` field names the int8 file (its sha256 checked on load like
the fp32 one's) and the model card's `int8` entry keeps the figures and the fp32 file it was measured against.
Here in the CLI rather than in studio.tuning: the figures are the runtime's own predictions (studio.runtime), which
tuning may not import.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from studio.recognizer.format import RecognizerError

#: the lowest verdict agreement with fp32 an int8 tower ships with (1 in 50 images may flip, at the band's edge)
MIN_AGREEMENT = 0.98
#: the method `--int8` uses: dynamic (measured against static in docs/benchmarks.md: as fast or faster on this
#: CPU's int8 matmuls, and no activation range to get wrong on images unlike the calibration set)
DEFAULT_METHOD = "dynamic"


class Int8Refused(RecognizerError):
    """The int8 tower disagrees with fp32 on too many of the project's images: the message gives the figures."""


def labelled_images(project: Any) -> list[Path]:
    return [project.image_path(e) for e in project.labelled()]


def compare(doc: dict[str, Any], fp32: Any, int8: Any, images: list[Any]) -> dict[str, Any]:
    """The figures of int8 against fp32 on `images` (paths or uint8 RGB), predicted by the recognizer `doc`."""
    import warnings

    from studio.runtime import RandomWeightsWarning, Recognizer

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RandomWeightsWarning)  # the export says so itself
        a = Recognizer.from_document(doc, scorer=fp32)
        b = Recognizer.from_document(doc, scorer=int8)
    pa, pb = [], []
    for i in range(0, len(images), 8):  # a few images' copies per forward, not the whole project's at once
        pa += a.predict_batch(images[i : i + 8])
        pb += b.predict_batch(images[i : i + 8])
    has_p = all(p.p is not None for p in pa + pb)
    delta = [
        abs((x.p if has_p else x.score) - (y.p if has_p else y.score)) for x, y in zip(pa, pb, strict=True)
    ]
    agree = [x.state == y.state for x, y in zip(pa, pb, strict=True)]
    return {
        "images": len(images),
        "max_abs_dp" if has_p else "max_abs_dscore": float(max(delta)) if delta else 0.0,
        "agreement": float(np.mean(agree)) if agree else 1.0,
    }


def attach_int8(
    doc: dict[str, Any],
    json_path: str | os.PathLike,
    project: Any,
    *,
    method: str = DEFAULT_METHOD,
    min_agreement: float = MIN_AGREEMENT,
) -> dict[str, Any]:
    """The document (already carrying its fp32 `onnx` tower beside json_path) with the int8 tower in its place,
    written as <stem>.int8.onnx, and the figures in model_card.int8. Int8Refused below min_agreement."""
    from studio.models import onnx_backend
    from studio.models.onnx_quant import quantize_tower
    from studio.models.preprocess import resize_first_inputs

    if doc.get("onnx") is None:
        raise RecognizerError("--int8 quantizes the ONNX tower: export with --onnx too")
    folder = Path(json_path).parent
    fp32_path = folder / doc["onnx"]["file"]
    images = labelled_images(project)
    if not images:
        raise RecognizerError(
            "--int8 measures the int8 tower against fp32 on the project's labelled images, and it has none"
        )
    fp32 = onnx_backend.load(
        fp32_path, expect_sha256=doc["onnx"]["sha256"], expect_external=doc["onnx"].get("external", {})
    )
    calibration = None
    if method == "static":
        from studio.imageio import read_image

        calibration = [
            resize_first_inputs(
                fp32.preprocess,
                [read_image(p) for p in images[i : i + 8]],
                1,
                0.0,
                str(doc["preprocess"]["order"]),
            )
            for i in range(0, len(images), 8)
        ]
    target = Path(json_path).with_suffix(".int8.onnx")
    field = quantize_tower(fp32_path, target, method, calibration)
    int8 = onnx_backend.load(target, expect_sha256=field["sha256"])
    figures = {"method": method, **compare(doc, fp32, int8, images)}
    if figures["agreement"] < min_agreement:
        target.unlink(missing_ok=True)
        delta = ", ".join(f"{k} {v:.4f}" for k, v in figures.items() if k.startswith("max_abs"))
        raise Int8Refused(
            f"the int8 tower ({method}) agrees with fp32 on {figures['agreement']:.1%} of the project's "
            f"{figures['images']} labelled images ({delta}), below the {min_agreement:.0%} an int8 tower ships "
            "with; the recognizer keeps its fp32 tower. Try --int8-method static, or export without --int8"
        )
    card = {
        **doc["model_card"],
        "int8": {**figures, "min_agreement": min_agreement, "fp32": dict(doc["onnx"])},
    }
    return {**doc, "onnx": {"file": target.name, **field}, "model_card": card}
