"""The speed bench's table (studio.bench.speed --quick): its columns and rows, never its timings."""

from __future__ import annotations

import pytest

pytest.importorskip("onnxruntime")


def test_quick_speed_bench_prints_the_floor_and_every_row(capsys, datasets_dir, monkeypatch):
    from studio.bench import speed

    monkeypatch.setenv("STUDIO_DATASETS", str(datasets_dir))
    assert speed.main(["--quick", "--reps", "1"]) == 0
    out = capsys.readouterr().out
    assert "sgemm floor (numpy float32 1024², best of 5): 1 thread " in out and "2 threads" in out
    lines = out.splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("model "))
    assert lines[head].split() == [
        "model",
        "backend",
        "thr",
        "GFLOP/copy",
        "predict",
        "ms",
        "CPU",
        "ms",
        "GFLOP/s",
        "sgemm",
        "GFLOP/s",
        "achieved",
    ]
    rows = [line.split() for line in lines[head + 2 : head + 6]]
    assert [(r[0], r[1], r[2]) for r in rows] == [
        ("tiny:itr", "torch", "1"),
        ("tiny:itr", "torch", "2"),
        ("tiny:itr", "onnx", "1"),
        ("tiny:itr", "onnx", "2"),
    ]
    for r in rows:
        assert float(r[3]) > 0 and float(r[4]) > 0 and r[-1].endswith("%")
    assert "compute_scores beside the bare forward, tiny:itr, 1 real photos × 5 copies" in out
    assert any(line.strip().startswith("torch  bare forward") for line in lines)
    assert any(line.strip().startswith("onnx   bare forward") for line in lines)
    scoring = [line for line in lines if line.strip().startswith(("torch  bare", "onnx   bare"))]
    # CPU beside wall, the prompt's text forward counted with the model's work (a busy machine's waiting aside)
    assert len(scoring) == 2 and all("CPU: image forward" in s and "text forward" in s for s in scoring)
    assert "int8 against fp32 (onnxruntime, 1 thread), tiny:itr" in out
    methods = [
        line.split("  ")[1].strip()
        for line in lines
        if line.startswith("  fp32") or line.startswith("  int8")
    ]
    assert methods == ["fp32", "int8 dynamic", "int8 static"]
    assert all("agreement" in line and "max |Δscore|" in line for line in lines if line.startswith("  int8 "))


def test_make_bench_runs_the_speed_bench():
    from studio.bench.__main__ import MODULES

    assert "speed" in MODULES


def test_light_bench_times_the_resize_alone():
    from studio.augment import REDUCE_FIRST, RESIZE_FIRST
    from studio.bench import light

    out = light.resize_kernel(2)
    want = {(m, o) for m in ("tiny:itr", "ViT-B-32") for o in (RESIZE_FIRST, REDUCE_FIRST)} | {"integer 2×"}
    assert set(out) == want and all(v > 0 for v in out.values())
