"""The ONNX tower's files: the recognizer's checksums cover every file onnxruntime loads (the graph and its external
data), checked before it reads any; the exporter writes one self-contained file where the size allows, and says so
when the disk is full; a file name the system cannot take is a recognizer error."""

from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from studio import recognizer as rec
from studio.models import onnx_files

REPO = Path(__file__).resolve().parents[1]
pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")


@pytest.fixture(scope="module")
def exported(tmp_path_factory, _private_cache):
    """`studio export --onnx` of a tiny:itr ALL recognizer, and the same tower written with external data."""
    from studio.cli import main
    from studio.models import create_scorer
    from studio.models.onnx_export import export_image_tower
    from studio.project import create_project

    root = tmp_path_factory.mktemp("onnx-files")
    project = create_project(root / "door", template="room", model="tiny:itr")
    out = root / "single" / "door.json"
    out.parent.mkdir()
    assert main(["export", str(project.root), "-o", str(out), "--setting", "all", "--onnx"]) == 0
    split = root / "split"
    split.mkdir()
    files = export_image_tower(
        create_scorer("tiny:itr", device="cpu"), split / "door.onnx", single_file_limit=0
    )
    doc = {**rec.load_document(out), "onnx": {"file": "door.onnx", **files}}
    rec.save(doc, split / "door.json")
    return out, split / "door.json"


def _photos(n: int = 3) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(n)]


def test_the_field_numbers_are_onnx_protos():
    import onnx.onnx_ml_pb2 as pb

    def number(message: str, field: str) -> int:
        return getattr(pb, message).DESCRIPTOR.fields_by_name[field].number

    assert onnx_files._MODEL == {
        number("ModelProto", "graph"): "graph",
        number("ModelProto", "functions"): "function",
    }
    assert onnx_files._GRAPH == {
        number("GraphProto", "node"): "node",
        number("GraphProto", "initializer"): "tensor",
        number("GraphProto", "sparse_initializer"): "sparse",
    }
    assert onnx_files._NODE == {number("NodeProto", "attribute"): "attribute"}
    assert onnx_files._FUNCTION == {number("FunctionProto", "node"): "node"}
    assert onnx_files._SPARSE == {number("SparseTensorProto", "values"): "tensor", 2: "tensor"}
    assert number("SparseTensorProto", "indices") == 2
    attribute = {"t": "tensor", "g": "graph", "tensors": "tensor", "graphs": "graph"}
    attribute |= {"sparse_tensor": "sparse", "sparse_tensors": "sparse"}
    assert onnx_files._ATTRIBUTE == {number("AttributeProto", k): v for k, v in attribute.items()}
    assert onnx_files.TENSOR_EXTERNAL_DATA == number("TensorProto", "external_data")
    assert onnx_files.TENSOR_DATA_LOCATION == number("TensorProto", "data_location")


def test_external_files_are_found_in_initializers_and_subgraphs(tmp_path):
    import onnx
    import onnx.helper as h
    import onnx.numpy_helper as nh

    w = nh.from_array(np.ones((2, 2), np.float32), "W")
    inner_c = nh.from_array(np.ones((2, 2), np.float32), "C")
    then = h.make_graph(
        [h.make_node("Constant", [], ["y"], value=inner_c)],
        "then",
        [],
        [h.make_tensor_value_info("y", 1, [2, 2])],
    )
    node = h.make_node("If", ["cond"], ["y"], then_branch=then, else_branch=then)
    graph = h.make_graph(
        [node, h.make_node("MatMul", ["y", "W"], ["z"])],
        "g",
        [h.make_tensor_value_info("cond", onnx.TensorProto.BOOL, [])],
        [h.make_tensor_value_info("z", 1, [2, 2])],
        [w],
    )
    model = h.make_model(graph, opset_imports=[h.make_opsetid("", 18)])
    assert onnx_files.external_files(model.SerializeToString()) == []
    onnx.save_model(
        model,
        tmp_path / "m.onnx",
        save_as_external_data=True,
        all_tensors_to_one_file=False,
        size_threshold=0,
        convert_attribute=True,
    )
    found = onnx_files.external_files((tmp_path / "m.onnx").read_bytes())
    assert (
        sorted(found) == sorted(p.name for p in tmp_path.iterdir() if p.name != "m.onnx") and len(found) == 2
    )


def test_the_exporter_writes_one_self_contained_file_where_the_size_allows(exported):
    single, _split = exported
    doc = rec.load_document(single)
    assert set(doc["onnx"]) == {"file", "sha256"}
    assert onnx_files.external_files(single.with_suffix(".onnx").read_bytes()) == []
    assert sorted(p.name for p in single.parent.iterdir()) == ["door.json", "door.onnx"]


def test_external_weights_are_under_the_checksum(exported, tmp_path):
    from studio.runtime import Recognizer

    single, split = exported
    doc = rec.load_document(split)
    assert list(doc["onnx"]["external"]) == ["door.onnx.data"]
    assert onnx_files.external_files(split.with_suffix(".onnx").read_bytes()) == ["door.onnx.data"]
    photos = _photos()
    want = Recognizer.load(single, backend="onnx").scores(photos)
    np.testing.assert_allclose(Recognizer.load(split, backend="onnx").scores(photos), want, atol=1e-6)

    # The red team's swap: other weights of the same size beside the same graph.
    for f in split.parent.iterdir():
        shutil.copy(f, tmp_path / f.name)
    data = bytearray((tmp_path / "door.onnx.data").read_bytes())
    weights = np.frombuffer(bytes(data[: len(data) // 4 * 4]), np.float32) * 3
    data[: weights.nbytes] = weights.tobytes()
    (tmp_path / "door.onnx.data").write_bytes(bytes(data))
    with pytest.raises(
        rec.RecognizerError, match=r"differs from the recognizer's onnx.external\['door.onnx.data'\]"
    ):
        Recognizer.load(tmp_path / "door.json", backend="onnx")

    # A recognizer whose checksums leave the weights out (the old format) is refused, not run on them.
    uncovered = {**doc, "onnx": {k: v for k, v in doc["onnx"].items() if k != "external"}}
    (tmp_path / "uncovered.json").write_text(json.dumps(uncovered))
    with pytest.raises(rec.RecognizerError, match="checksums do not cover"):
        Recognizer.load(tmp_path / "uncovered.json", backend="onnx")
    (tmp_path / "door.onnx.data").unlink()
    with pytest.raises(rec.RecognizerError, match="external data .*door.onnx.data is missing"):
        Recognizer.load(tmp_path / "door.json", backend="onnx")


def test_external_data_outside_the_towers_folder_is_refused(exported, tmp_path):
    """A graph naming ../weights (or an absolute path) is refused before anything is read."""
    from studio.models import ModelLoadError, onnx_backend

    _single, split = exported
    graph = split.with_suffix(".onnx").read_bytes()
    for elsewhere in ("../door.onnx.dat", "/etc/passwd.dat.."):
        forged = graph.replace(b"door.onnx.data", elsewhere.encode()[: len("door.onnx.data")].ljust(14, b"x"))
        (tmp_path / "forged.onnx").write_bytes(forged)
        with pytest.raises(ModelLoadError, match="not a file beside it"):
            onnx_backend.load(tmp_path / "forged.onnx")


def test_a_5005_character_onnx_file_name_is_a_recognizer_error(exported, tmp_path):
    from studio.runtime import Recognizer

    single, _split = exported
    doc = rec.load_document(single)
    doc["onnx"]["file"] = "a" * 5000 + ".onnx"
    with pytest.raises(rec.RecognizerError, match="onnx"):
        rec.validate(doc)
    (tmp_path / "long.json").write_text(json.dumps(doc))
    with pytest.raises(rec.RecognizerError, match="onnx"):
        Recognizer.load(tmp_path / "long.json", backend="onnx")
    doc["onnx"] = {**rec.load_document(single)["onnx"], "external": {"a" * 300: "0" * 64}}
    with pytest.raises(rec.RecognizerError, match="onnx"):
        rec.validate(doc)


def _child(args: list[str], fsize: int, env: dict[str, str]) -> subprocess.CompletedProcess:
    def limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, resource.RLIM_INFINITY))

    return subprocess.run(
        [sys.executable, *args],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO), **env},
        cwd=REPO,
        preexec_fn=limit,
        timeout=600,
    )


def test_export_onnx_on_a_full_disk_names_the_file_and_keeps_the_recognizer(tmp_path, _private_cache):
    """RLIMIT_FSIZE in the child: the tower (~1 MB) cannot be written, the JSON (a few kB) can."""
    from studio.models import tiny
    from studio.project import create_project

    tiny.build_itr()
    project = create_project(tmp_path / "door", template="room", model="tiny:itr")
    out = tmp_path / "out" / "door.json"
    out.parent.mkdir()
    done = _child(
        ["-m", "studio", "export", str(project.root), "-o", str(out), "--setting", "all", "--onnx"],
        fsize=200_000,
        env={},
    )
    assert done.returncode == 2, done.stderr[-3000:]
    assert "Traceback" not in done.stderr
    assert f"{out.with_suffix('.onnx')}: the ONNX image tower could not be written" in done.stderr
    assert f"saved to {out}" in done.stderr
    assert sorted(p.name for p in out.parent.iterdir()) == ["door.json"]  # nothing partial beside it
    assert "onnx" not in rec.load_document(out)


def test_a_tiny_models_first_build_on_a_full_disk_names_the_file(tmp_path):
    code = """
from studio.models import ModelLoadError, create_scorer
try:
    create_scorer("tiny:itr", device="cpu")
except ModelLoadError as err:
    print("REFUSED:", err)
"""
    done = _child(["-c", code], fsize=50_000, env={"STUDIO_CACHE": str(tmp_path / "cache")})
    assert "REFUSED:" in done.stdout, done.stderr[-3000:]
    assert "open_clip_model.safetensors: the tiny model could not be written" in done.stdout
    assert "Traceback" not in done.stderr
    kept = sorted(p.name for p in (tmp_path / "cache" / "tiny").rglob("*") if p.is_file())
    assert kept == ["studio-tiny-clip-v1.json"]  # its config, written before: what was made stays
