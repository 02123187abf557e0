"""Issue 11 §4, the command line: a full disk (RLIMIT_FSIZE in the child: writes past it fail with EFBIG as on a
full disk) gives a message, not a traceback, and `studio tune` keeps its result; `studio predict` goes on past
non-UTF-8 file names and never prints a recognizer's control characters raw."""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from studio import imageio
from studio.cli import main
from studio.project import create_project

REPO = Path(__file__).resolve().parents[1]


def _studio(
    *args: str | bytes, fsize: int | None = None, cwd: Path | None = None, env: dict | None = None
) -> subprocess.CompletedProcess:
    def limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        if fsize is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, resource.RLIM_INFINITY))

    env = {**os.environ, "PYTHONPATH": str(REPO), "LC_ALL": "C.UTF-8", "PYTHONIOENCODING": "", **(env or {})}
    return subprocess.run(
        [sys.executable, "-m", "studio", *args],
        capture_output=True,
        env=env,
        cwd=cwd or REPO,
        preexec_fn=limit,
        timeout=600,
    )


def _labelled_project(tmp_path: Path) -> Path:
    from studio.models import tiny

    tiny.build_itr()  # its weights are written before the child's disk fills up
    rng = np.random.default_rng(0)
    for state in ("open", "closed"):
        (tmp_path / "src" / state).mkdir(parents=True)
        for i in range(3):
            rgb = rng.integers(0, 255, (16, 16, 3), dtype=np.uint8)
            (tmp_path / "src" / state / f"{i}.png").write_bytes(imageio.encode_png(rgb))
    create_project(
        tmp_path / "p", template="room", model="tiny:itr", images_from=tmp_path / "src", opt_per_state=2
    )
    return tmp_path / "p"


def test_score_on_a_full_disk_says_so_without_a_traceback(tmp_path):
    from studio.models import create_scorer
    from studio.models.onnx_scoring import with_backend

    root = _labelled_project(tmp_path)
    # A first `studio score` exports tiny:itr's ONNX image tower into the studio cache, and at this file size
    # limit that export fails first (a clear message too, exit 2): made here, before the child's disk fills, as
    # an earlier test of the same worker would have (this test failed when its file ran alone or first).
    with_backend(create_scorer("tiny:itr", device="cpu"), "auto")
    done = _studio("score", str(root), "--cache", str(tmp_path / "cache"), "--no-progress", fsize=4096)
    err = done.stderr.decode()
    assert done.returncode == 1, err
    assert "Traceback" not in err
    assert "the score cache" in err and "could not be written" in err and "disk full" in err


def test_tune_that_cannot_save_its_run_says_so_and_keeps_the_result(tmp_path):
    """The disk fills while the GA runs: the minutes of tuning must survive the failed save. (Here the save fails
    because runs/ is a file: the score cache needs more room than a run file, so RLIMIT_FSIZE cannot tell them apart.)"""
    root = _labelled_project(tmp_path)
    (root / "runs").write_text("in the way")
    keep = tmp_path / "tmp"
    keep.mkdir()
    done = _studio(
        "tune",
        str(root),
        "--cache",
        str(tmp_path / "cache"),
        "--no-progress",
        "--generations",
        "3",
        "--population",
        "10",
        env={"TMPDIR": str(keep)},
    )
    err = done.stderr.decode()
    assert done.returncode == 2, err
    assert "Traceback" not in err
    assert "the tuning run in" in err and "could not be written" in err and f"kept in {keep}" in err
    (kept,) = keep.glob("studio-run-*.json")
    run = json.loads(kept.read_text())
    assert run["model_spec"] == "tiny:itr" and len(run["prompts"]) > 0


@pytest.fixture(scope="module")
def recognizer(tmp_path_factory) -> Path:
    where = tmp_path_factory.mktemp("rec")
    create_project(where / "p", template="room", model="tiny:itr")
    assert main(["export", str(where / "p"), "-o", str(where / "r.json"), "--setting", "all"]) == 0
    return where / "r.json"


# In process (a child would spend most of its time importing torch and open_clip): argv carries a non-UTF-8 name
# as Python decodes it (os.fsdecode: surrogateescape), and capsys's stream refuses lone surrogates as a UTF-8
# terminal does, so a name printed unescaped fails here as it would in a shell.
def test_predict_goes_on_past_non_utf8_file_names(tmp_path, recognizer, monkeypatch, capsys):
    png = imageio.encode_png(np.zeros((16, 16, 3), np.uint8))
    names = [b"caf\xe9.png", b"plain.png", b"\xff\xfe.png"]
    for name in names:
        with open(os.path.join(os.fsencode(tmp_path), name), "wb") as fh:
            fh.write(png)
    monkeypatch.chdir(tmp_path)
    argv = [os.fsdecode(n) for n in names]
    assert main(["predict", str(recognizer), *argv]) == 0
    out = capsys.readouterr().out
    assert [line.split("\t")[0] for line in out.splitlines()] == [
        "caf\\xe9.png",
        "plain.png",
        "\\xff\\xfe.png",
    ]
    assert main(["predict", str(recognizer), "--json", *argv]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 3


def test_predict_prints_a_recognizers_note_with_control_characters_escaped(tmp_path, recognizer, capsys):
    doc = json.loads(recognizer.read_text())
    doc["model_card"]["note"] = "\x1b[2J\x1b]0;owned\x07 fine print"
    evil = tmp_path / "evil.json"
    evil.write_text(json.dumps(doc))
    png = tmp_path / "a.png"
    png.write_bytes(imageio.encode_png(np.zeros((16, 16, 3), np.uint8)))
    assert main(["predict", str(evil), str(png)]) == 0
    err = capsys.readouterr().err
    assert "\x1b" not in err and "\x07" not in err
    assert "\\x1b[2J\\x1b]0;owned\\x07 fine print" in err


def test_predict_refuses_a_thread_count_out_of_range_instead_of_segfaulting(tmp_path, recognizer):
    """Issue 30 (8): `--threads 100000` crashed `studio predict` (SIGSEGV in the libraries' thread pools). In a
    child: a crash must not take the test run with it. The library call is checked too (Recognizer.load)."""
    png = tmp_path / "a.png"
    png.write_bytes(imageio.encode_png(np.zeros((16, 16, 3), np.uint8)))
    for bad in ("100000", "-3", "many"):
        done = _studio("predict", str(recognizer), str(png), "--threads", bad)
        err = done.stderr.decode()
        assert done.returncode == 2, (done.returncode, err[-1500:])
        assert "--threads" in err and "Traceback" not in err, err
    code = (
        "import sys\nfrom studio.runtime import Recognizer\nfrom studio.recognizer import RecognizerError\n"
        "try:\n    Recognizer.load(sys.argv[1], threads=100000)\n"
        "except RecognizerError as err:\n    print('REFUSED:', err)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run(
        [sys.executable, "-c", code, str(recognizer)], capture_output=True, text=True, env=env
    )
    assert done.returncode == 0 and "threads must be a count from 1 to 1024" in done.stdout, (
        done.returncode,
        done.stdout,
        done.stderr[-1500:],
    )
    assert main(["predict", str(recognizer), str(png), "--threads", "2"]) == 0  # a sound count still runs
