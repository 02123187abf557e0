"""`studio export --onnx --int8` on the shared photos (tiny:itr, random weights: the figures are agreement with
fp32, never accuracy): the int8 tower named with its sha256, its figures in the card, refused below the level."""

from __future__ import annotations

import json

import numpy as np
import pytest

from studio import recognizer as rec

pytest.importorskip("onnxruntime")


@pytest.fixture(scope="module")
def exported(tmp_path_factory, _private_cache, datasets_dir):
    from studio.cli import main
    from studio.project import create_project

    root = tmp_path_factory.mktemp("int8")
    project = create_project(
        root / "door",
        template="room",
        model="tiny:itr",
        images_from=datasets_dir / "doordetect-states" / "room_door",
    )
    out = root / "out" / "door.json"
    out.parent.mkdir()
    assert main(["export", str(project.root), "-o", str(out), "--setting", "all", "--onnx", "--int8"]) == 0
    return project, out


def test_the_int8_tower_is_named_with_its_sha256_and_measured_in_the_card(exported, capsys):
    from studio.models.onnx_backend import file_sha256

    project, out = exported
    doc = rec.load_document(out)
    assert doc["onnx"]["file"] == "door.int8.onnx"
    assert doc["onnx"]["sha256"] == file_sha256(out.with_name("door.int8.onnx"))
    q = doc["model_card"]["int8"]
    assert q["method"] == "dynamic" and q["images"] == len(project.labelled()) > 0
    assert q["agreement"] >= q["min_agreement"] == 0.98
    assert 0 <= q["max_abs_dscore"] < 0.05  # no calibration in an ALL export: |Δscore|, not |Δp|
    # the fp32 tower it was measured against is kept beside, and named
    assert q["fp32"]["sha256"] == file_sha256(out.with_name(q["fp32"]["file"]))
    # and the card's figures are what the file predicts: re-measured here
    from studio.cli.int8_export import compare, labelled_images
    from studio.models import onnx_backend

    fp32 = onnx_backend.load(out.with_name(q["fp32"]["file"]))
    int8 = onnx_backend.load(out.with_name("door.int8.onnx"))
    again = compare(doc, fp32, int8, labelled_images(project))
    assert again["agreement"] == q["agreement"] and again["max_abs_dscore"] == pytest.approx(
        q["max_abs_dscore"]
    )


def test_the_int8_recognizer_loads_only_with_its_checksum(exported, tmp_path):
    import shutil

    from studio.runtime import Recognizer

    _, out = exported
    r = Recognizer.load(out, backend="onnx")
    frame = np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    assert r.predict(frame).state in ("open", "closed")
    for f in out.parent.iterdir():
        shutil.copy(f, tmp_path / f.name)
    data = bytearray((tmp_path / "door.int8.onnx").read_bytes())
    data[len(data) // 2] ^= 1
    (tmp_path / "door.int8.onnx").write_bytes(bytes(data))
    with pytest.raises(rec.RecognizerError, match="sha256"):
        Recognizer.load(tmp_path / "door.json", backend="onnx")


def test_an_int8_tower_that_flips_verdicts_is_refused_with_the_figures(exported, tmp_path):
    """A threshold put between one image's fp32 and int8 scores: that verdict flips, 1 of the project's images."""
    import shutil

    from studio.cli.int8_export import Int8Refused, attach_int8, labelled_images
    from studio.models import onnx_backend
    from studio.runtime import Recognizer

    project, out = exported
    doc = rec.load_document(out)
    fp32_field = doc["model_card"]["int8"]["fp32"]
    shutil.copy(out.with_name(fp32_field["file"]), tmp_path / fp32_field["file"])
    base = {
        **doc,
        "onnx": fp32_field,
        "model_card": {k: v for k, v in doc["model_card"].items() if k != "int8"},
    }
    images = labelled_images(project)
    fp32 = Recognizer.from_document(base, scorer=onnx_backend.load(tmp_path / fp32_field["file"]))
    int8 = Recognizer.from_document(base, scorer=onnx_backend.load(out.with_name("door.int8.onnx")))
    a, b = fp32.scores(images), int8.scores(images)
    i = int(np.argmax(np.abs(a - b)))
    assert a[i] != b[i]
    flipped = json.loads(json.dumps(base))
    flipped["decision"]["threshold"] = float((a[i] + b[i]) / 2)
    with pytest.raises(
        Int8Refused, match=r"agrees with fp32 on \d+\.\d% of the project's \d+ labelled images"
    ):
        attach_int8(flipped, tmp_path / "door.json", project)
    assert not (tmp_path / "door.int8.onnx").exists()  # nothing shipped
    ok = attach_int8(
        flipped, tmp_path / "door.json", project, min_agreement=0.5
    )  # a lower stated level takes it
    assert ok["model_card"]["int8"]["agreement"] < 1.0 and ok["onnx"]["file"] == "door.int8.onnx"


def test_int8_without_onnx_is_a_user_error(exported, capsys):
    from studio.cli import main

    project, out = exported
    assert main(["export", str(project.root), "-o", str(out.with_name("x.json")), "--int8"]) == 2
    assert "--int8 quantizes the ONNX image tower: give --onnx too" in capsys.readouterr().err


def test_the_dynamic_int8_tower_quantizes_the_matmuls_and_leaves_the_convolution_in_fp32(exported):
    """onnxruntime's ConvInteger is slower than its fp32 Conv: the patch embedding stays fp32 (ViT-B-32 at one
    thread: 1.56× of fp32 with it quantized, 2.10× without; docs/benchmarks.md "int8")."""
    import onnx

    _, out = exported
    fp32_ops = {
        n.op_type
        for n in onnx.load(
            str(out.with_name(rec.load_document(out)["model_card"]["int8"]["fp32"]["file"]))
        ).graph.node
    }
    ops = [n.op_type for n in onnx.load(str(out.with_name("door.int8.onnx"))).graph.node]
    assert "Conv" in fp32_ops and "Conv" in ops and "ConvInteger" not in ops
    assert ops.count("MatMulInteger") > 0
