"""`studio watch` over a robot log with corrupt frames among good ones: each is skipped (logged with its index and
time, counted in the summary) and the rest of the log is read; `--strict` stops at the first, as before; a source
that is itself broken still stops the watch."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from studio.cli import main
from tests import fixtures_models
from tests import fixtures_robot as fr

tiny_itr = fixtures_models.tiny_itr
BAD_PNG, BAD_MESSAGE = 2, 5  # frame 2: data that is not an image; frame 5: bytes that are not a message


@pytest.fixture(scope="module")
def recognizer(tiny_itr, tmp_path_factory):
    return fr.build_recognizer(tiny_itr, tmp_path_factory.mktemp("skips") / "door.json")


def write_log_with_bad_frames(folder: Path, frames: list[np.ndarray]) -> Path:
    """A ROS 2 bag (MCAP) of CompressedImage PNGs, frame BAD_PNG's data garbage, frame BAD_MESSAGE not CDR at all."""
    import cv2
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    kind = "sensor_msgs/msg/CompressedImage"
    Msg, Header, Time = (
        ts.types[kind],
        ts.types["std_msgs/msg/Header"],
        ts.types["builtin_interfaces/msg/Time"],
    )
    with Writer(folder, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection(fr.TOPIC, kind, typestore=ts)
        for i, f in enumerate(frames):
            if i == BAD_MESSAGE:
                writer.write(conn, fr.log_ns(i), b"\x00\x01\x00\x00\xff")
                continue
            ok, png = cv2.imencode(".png", np.ascontiguousarray(f[..., ::-1]))
            data = np.frombuffer(b"not an image at all", np.uint8) if i == BAD_PNG else png.reshape(-1)
            msg = Msg(header=Header(stamp=Time(sec=0, nanosec=0), frame_id="cam"), format="png", data=data)
            writer.write(conn, fr.log_ns(i), ts.serialize_cdr(msg, kind))
    return folder


def test_a_log_with_corrupt_frames_is_read_whole(recognizer, capsys, tmp_path):
    frames = fr.sequence_frames()
    log = write_log_with_bad_frames(tmp_path / "bag", frames)
    capsys.readouterr()
    assert main(["watch", str(recognizer), "--source", str(log), "--no-progress"]) == 0
    captured = capsys.readouterr()
    lines = [json.loads(x) for x in captured.out.splitlines()]
    read = [x for x in lines if x["type"] == "frame"]
    summary = lines[-1]
    assert summary["type"] == "summary" and summary["skipped"] == 2
    assert summary["frames"] == len(read) == len(frames) - 2
    good = [i for i in range(len(frames)) if i not in (BAD_PNG, BAD_MESSAGE)]
    assert [x["t"] for x in read] == pytest.approx([fr.log_ns(i) * 1e-9 for i in good], abs=1e-6)
    for index in (BAD_PNG, BAD_MESSAGE):
        assert f"watch: frame {index} at {fr.log_ns(index) * 1e-9:.3f} s skipped:" in captured.err
    assert "not a readable image" in captured.err
    assert "2 frames skipped" in captured.err


def test_strict_stops_at_the_first_bad_frame(recognizer, capsys, tmp_path):
    log = write_log_with_bad_frames(tmp_path / "bag", fr.sequence_frames())
    capsys.readouterr()
    assert main(["watch", str(recognizer), "--source", str(log), "--no-progress", "--strict"]) == 2
    captured = capsys.readouterr()
    assert f"frame {BAD_PNG} at {fr.log_ns(BAD_PNG) * 1e-9:.3f} s cannot be decoded" in captured.err
    assert len([x for x in captured.out.splitlines() if '"type":"frame"' in x]) == BAD_PNG


def test_a_folder_with_an_unreadable_image_goes_on(recognizer, capsys, tmp_path):
    from studio.imageio import encode_png

    folder = tmp_path / "frames"
    folder.mkdir()
    for i, f in enumerate(fr.sequence_frames()[:4]):
        (folder / f"{i:03d}.png").write_bytes(b"truncated" if i == 1 else encode_png(f))
    capsys.readouterr()
    assert main(["watch", str(recognizer), "--source", str(folder), "--no-progress"]) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out.splitlines()[-1])
    assert (summary["frames"], summary["skipped"]) == (3, 1)
    assert "watch: frame 1 at 1.000 s skipped:" in captured.err and "001.png" in captured.err


def test_a_broken_log_still_stops_the_watch(recognizer, capsys, tmp_path):
    log = write_log_with_bad_frames(tmp_path / "bag", fr.sequence_frames())
    mcap = next(log.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])  # the file itself cut short: no frame after that can be read
    capsys.readouterr()
    assert main(["watch", str(recognizer), "--source", str(log), "--no-progress"]) == 2
    assert "studio: error:" in capsys.readouterr().err
