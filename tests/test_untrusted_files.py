"""Issue 30 §3: a file read from outside (a recognizer, the ONNX files beside it, a project's JSON) is checked as a
regular file of bounded size on the opened file, before a byte is read or hashed (studio.bounded), and the ROS
node's core, refusing such a file at a reload, keeps answering with the recognizer it had.

The three files the red team used: /dev/zero (never ends), a FIFO (an open for reading blocks until a writer
comes) and a sparse file of 1.5 GB (truncate: no real bytes). Each call that could hang runs in a thread joined
with a generous bound, so a regression fails here instead of hanging the suite; the bound is not a speed claim.
"""

from __future__ import annotations

import os
import re
import resource
import threading
from pathlib import Path
from types import SimpleNamespace

import pytest

from studio import bounded
from studio import recognizer as rec
from studio.recognizer import io as recognizer_io
from studio.runtime import Recognizer
from studio.runtime.node import Incoming, NodeCore
from studio.runtime.node_options import NodeSettings
from tests import fixtures_models
from tests import fixtures_robot as fr

tiny_itr = fixtures_models.tiny_itr

HUGE = 1_500_000_000  # the red team's reload: 1.5 GB (sparse here)
KINDS = ("zero", "fifo", "huge")
#: What each refusal says about the file (the limit is said for a file that is too big).
SAYS = {
    "zero": "a device, not a regular file",
    "fifo": r"a pipe \(FIFO\), not a regular file",
    "huge": "1500 MB",
}


def _plant(path: Path, kind: str) -> None:
    """Put at `path` (absent) one of the red team's files."""
    if kind == "zero":
        path.symlink_to("/dev/zero")
    elif kind == "fifo":
        os.mkfifo(path)
    else:
        with open(path, "wb") as fh:
            fh.truncate(HUGE)


def _unblock(path: Path) -> None:
    """Open a FIFO for writing without blocking, so a reader stuck in open() (the bug) returns."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_NONBLOCK)
        os.close(fd)
    except OSError:
        pass


def _returns(fn, path: Path, bound: float = 60.0):
    """fn()'s result or exception; a call still blocked after `bound` seconds fails the test (and is released)."""
    box: dict[str, object] = {}

    def run() -> None:
        try:
            box["result"] = fn()
        except BaseException as err:  # noqa: BLE001 - handed to the test
            box["error"] = err

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(bound)
    if thread.is_alive():
        _unblock(path)
        thread.join(5)
        pytest.fail(f"{fn} was still reading {path} after {bound:.0f} s: it blocked or read without a cap")
    if "error" in box:
        raise box["error"]  # type: ignore[misc]
    return box["result"]


# --- the helper --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_the_bounded_reader_refuses_before_reading(tmp_path, kind):
    path = tmp_path / "x.bin"
    _plant(path, kind)
    for call in (bounded.read_capped, bounded.sha256_capped):
        with pytest.raises(ValueError, match=SAYS[kind]) as err:
            _returns(lambda call=call: call(path, 20_000_000, what="test file"), path)
        assert str(path) in str(err.value)
    with pytest.raises(ValueError, match="20 MB" if kind == "huge" else "not a regular file"):
        _returns(lambda: bounded.read_capped(path, 20_000_000, what="test file"), path)


def test_the_bounded_reader_reads_a_regular_file_and_names_a_missing_one(tmp_path):
    path = tmp_path / "ok.bin"
    path.write_bytes(b"abc")
    assert bounded.read_capped(path, 3) == b"abc"
    with pytest.raises(ValueError, match="3 bytes; a file is at most 2 bytes"):
        bounded.read_capped(path, 2)
    with pytest.raises(ValueError, match="no such test file"):
        bounded.read_capped(tmp_path / "absent", 3, what="test file")
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="symbolic link to .*nowhere.*which does not exist"):
        bounded.sha256_capped(tmp_path / "dangling", 3)


# --- a recognizer ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_recognizer_load_refuses_each_file_before_reading_it(tmp_path, kind):
    path = tmp_path / "door.json"
    _plant(path, kind)
    with pytest.raises(rec.RecognizerError, match=SAYS[kind]) as err:
        _returns(lambda: Recognizer.load(path), path)
    assert str(path) in str(err.value)
    if kind == "huge":
        assert "a recognizer file is at most 20 MB" in str(err.value)
    with pytest.raises(rec.RecognizerError, match=SAYS[kind]):
        _returns(lambda: recognizer_io.file_sha256(path), path)


def test_recognizer_load_refuses_dev_zero_named_directly():
    with pytest.raises(rec.RecognizerError, match="/dev/zero: a device, not a regular file"):
        _returns(lambda: Recognizer.load("/dev/zero"), Path("/dev/zero"))


# --- the node's core ---------------------------------------------------------------------------------------------


class Log:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def info(self, msg: str) -> None:
        self.lines.append(msg)

    warn = error = info


def _frame(t: float, index: int = 7) -> Incoming:
    rgb = fr.door_frame(True, index)
    h, w, _ = rgb.shape
    stamp = SimpleNamespace(sec=int(t), nanosec=0)
    msg = SimpleNamespace(
        header=SimpleNamespace(stamp=stamp, frame_id="cam"),
        encoding="rgb8",
        height=h,
        width=w,
        step=w * 3,
        data=rgb.tobytes(),
    )
    return Incoming(msg, "sensor_msgs/msg/Image", 0.0)


def _score(out) -> float:
    return float(out.results[0].prediction.score)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("how", ["file watch", "reload service"])
def test_the_node_refuses_a_swapped_file_and_keeps_answering_with_the_old_one(tiny_itr, tmp_path, kind, how):
    path = fr.build_recognizer(tiny_itr, tmp_path / "door.json")
    good = path.read_bytes()
    log = Log()
    core = NodeCore(NodeSettings(recognizers=(str(path),), watch_files=False), "/t", log)
    first = core.process(_frame(10.0))
    assert first is not None
    path.unlink()
    _plant(path, kind)
    call = core.check_files if how == "file watch" else core.reload
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # kB
    ok, said = _returns(call, path)
    grew = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - peak
    assert grew < 500_000, f"the refusal read {grew / 1e3:.0f} MB first"  # the 1.5 GB file was not read
    assert (
        not ok
        and f"door: refused, the old recognizer keeps running ({path}: " in said
        and re.search(SAYS[kind], said)
    ), said
    assert "still running the old recognizer" in core.health.recognizer("door").error
    assert any("the old recognizer keeps running" in line for line in log.lines)
    # it still answers, with the recognizer it had: the same score for the same picture
    again = core.process(_frame(11.0))
    assert again is not None and _score(again) == _score(first)
    assert "door" in core.summary_json()  # the services still answer
    assert _returns(core.check_files, path) is None  # refused already, unchanged since: not read again
    # the good file back: the node takes it again and the error clears
    path.unlink()
    path.write_bytes(good)
    got = _returns(core.check_files, path)
    assert got is not None and got[0], got
    assert core.health.recognizer("door").error is None
    assert core.process(_frame(20.0)) is not None


@pytest.mark.parametrize("kind", KINDS)
def test_a_node_started_on_such_a_file_stops_with_the_refusal(tmp_path, kind):
    path = tmp_path / "door.json"
    _plant(path, kind)
    with pytest.raises(rec.RecognizerError, match=SAYS[kind]):
        _returns(lambda: NodeCore(NodeSettings(recognizers=(str(path),)), "/t", Log()), path)


# --- the ONNX files beside a recognizer ---------------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_an_onnx_graph_or_its_external_data_is_refused_before_onnxruntime_reads_it(tmp_path, kind):
    from studio.models import onnx_backend
    from studio.models.base import ModelLoadError

    path = tmp_path / "door.onnx"
    if kind == "huge":
        with open(path, "wb") as fh:
            fh.truncate(onnx_backend.MAX_GRAPH_BYTES + 1)  # sparse: over protobuf's own limit
    else:
        _plant(path, kind)
    says = "2147 MB" if kind == "huge" else SAYS[kind]
    with pytest.raises(ModelLoadError, match=says) as err:
        _returns(lambda: onnx_backend.load(path, expect_sha256="ab" * 32), path)
    assert str(path) in str(err.value) and "ONNX graph file" in str(err.value)
    data = tmp_path / "weights.bin"
    if kind == "huge":
        with open(data, "wb") as fh:
            fh.truncate(onnx_backend.MAX_EXTERNAL_BYTES + 1)
    else:
        _plant(data, kind)
    says = "8000 MB" if kind == "huge" else SAYS[kind]
    with pytest.raises(ModelLoadError, match=says):
        _returns(lambda: onnx_backend._read(data, "external data"), data)


# --- a project's own files ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_a_projects_labels_file_is_refused_before_it_is_read(tmp_path, kind):
    from studio.project import ProjectError, create_project, load_project

    project = create_project(tmp_path / "p", positive="open", negative="closed", template="room")
    project.save()
    labels = project.root / "labels.json"
    labels.unlink()
    _plant(labels, kind)
    with pytest.raises(ProjectError, match=SAYS[kind]) as err:
        _returns(lambda: load_project(project.root), labels)
    assert str(labels) in str(err.value)


@pytest.mark.parametrize("kind", ("zero", "fifo"))
def test_weights_a_recognizer_names_by_path_are_hashed_only_from_a_regular_file(tmp_path, kind, monkeypatch):
    """The weights' sha256 (streamed, no size cap that matters) is taken from the opened file: a FIFO or a device
    swapped in after the stat is refused, not waited on."""
    from studio.models import weights

    monkeypatch.setenv("STUDIO_CACHE", str(tmp_path / "cache"))
    path = tmp_path / "model.safetensors"
    _plant(path, kind)
    with pytest.raises(OSError, match=SAYS[kind]):
        _returns(lambda: weights.sha256_file(path), path)
