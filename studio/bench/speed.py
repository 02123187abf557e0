"""Speed at the machine's limit: each model's `predict` and scoring against this CPU's own sgemm rate, in one run.

The floor: numpy's float32 matrix product (1024², the BLAS kernel a forward's big matmuls use) at one and at two
threads, measured in this run. Each model's image-tower FLOPs per copy are counted by torch.utils.flop_counter on
one forward; a `predict` runs N_rand = 5 copies of a 640×480 frame (resize-then-shift, one batched forward), so
its achieved fraction is 5 · FLOPs ÷ its wall time ÷ the sgemm rate at the same thread count. Rows: torch and
onnxruntime (the tower exported once and cached, studio.models.onnx_scoring), one and two threads.

Then `compute_scores` beside the bare forward on the same copies of real photos, per back end (goal ≤ 1.10×), and,
where a GPU is present, the same predict on it. RANDOM weights (`openclip-random:`, `tiny:itr`): times only.
`python -m studio.bench.speed [--quick]`: --quick runs the tiny:itr row only (the smoke test's).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

N_RAND = 5
SIDE = 1024
TARGET = 0.50  # the goal for ViT-B-32 and MobileCLIP2-S0 at one thread
SCORING_GOAL = 1.10
INT8_TARGET = 1.8
FULL_MODELS = (
    "tiny:itr",
    "openclip-random:ViT-B-32/openai",
    "openclip-random:MobileCLIP2-S0/dfndr2b",
    "openclip-random:MobileCLIP2-S2/dfndr2b",
)
COLUMNS = (
    "model",
    "backend",
    "thr",
    "GFLOP/copy",
    "predict ms",
    "CPU ms",
    "GFLOP/s",
    "sgemm GFLOP/s",
    "achieved",
)


def sgemm_gflops(threads: int, reps: int = 5) -> float:
    """Best of `reps` float32 1024×1024 products at `threads` BLAS threads, in GFLOP/s (2·n³ per product)."""
    from threadpoolctl import threadpool_limits

    rng = np.random.default_rng(0)
    a = rng.random((SIDE, SIDE), dtype=np.float32)
    b = rng.random((SIDE, SIDE), dtype=np.float32)
    with threadpool_limits(limits=threads, user_api="blas"):
        a @ b  # warm-up: the kernel's buffers
        best = min(_timed(lambda: a @ b) for _ in range(reps))
    return 2.0 * SIDE**3 / best / 1e9


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def tower_flops(scorer: Any) -> int:
    """FLOPs of one copy through the image tower (torch's flop counter: matmuls and convolutions, 2 per MAC)."""
    return tower_flops_on(scorer, "cpu")


def tower_flops_on(scorer: Any, device: str) -> int:
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    pre = scorer.preprocess
    x = torch.zeros((1, 3, pre.height, pre.width), dtype=torch.float32, device=device)
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        scorer.model.encode_image(x)
    return int(counter.get_total_flops())


def frame(seed: int, h: int = 480, w: int = 640) -> np.ndarray:
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w]
    base = np.stack([x / w, y / h, (x + y) / (w + h)], axis=-1) * 200
    return np.clip(base + rng.normal(0, 20, (h, w, 3)), 0, 255).astype(np.uint8)


def _recognizer(scorer: Any, model_scorer: Any) -> Any:
    from studio.augment import RESIZE_FIRST
    from studio.bench.recognizers import all_door_document
    from studio.runtime import Recognizer

    doc, _ = all_door_document(scorer, order=RESIZE_FIRST, n_rand=N_RAND)
    return Recognizer.from_document(doc, scorer=model_scorer)


def time_predict(recognizer: Any, reps: int) -> tuple[float, float]:
    """(median wall ms, median process-CPU ms) of `predict` on fresh 640×480 frames, after one warm-up."""
    recognizer.predict(frame(1))
    wall, cpu = [], []
    for i in range(reps):
        img = frame(2 + i)
        t, c = time.perf_counter(), time.process_time()
        recognizer.predict(img)
        wall.append(1000 * (time.perf_counter() - t))
        cpu.append(1000 * (time.process_time() - c))
    return statistics.median(wall), statistics.median(cpu)


def predict_rows(
    spec: str, threads: list[int], reps: int, sgemm: dict[int, float], onnx_dir: Path
) -> list[dict]:
    """One row per (back end, thread count) for one model."""
    import warnings

    from studio.models import create_scorer
    from studio.models.onnx_scoring import cached_tower, onnxruntime_missing
    from studio.runtime.scorers import apply_threads

    warnings.filterwarnings("ignore", message=".*random weights.*")
    scorer = create_scorer(spec, device="cpu")
    flops = tower_flops(scorer)
    rows = []
    backends = ["torch"] + ([] if onnxruntime_missing() else ["onnx"])
    for backend in backends:
        for t in threads:
            apply_threads(t)
            model = scorer if backend == "torch" else cached_tower(scorer, onnx_dir, threads=t)
            wall, cpu = time_predict(_recognizer(scorer, model), reps)
            rate = N_RAND * flops / (wall / 1000) / 1e9
            rows.append(
                {
                    "model": spec.split(":", 1)[1].split("/")[0] if spec.startswith("openclip") else spec,
                    "spec": spec,
                    "backend": backend,
                    "threads": t,
                    "gflop": flops / 1e9,
                    "ms": wall,
                    "cpu_ms": cpu,
                    "rate": rate,
                    "sgemm": sgemm[t],
                    "achieved": rate / sgemm[t],
                }
            )
    return rows


def gpu_rows(spec: str, reps: int, onnx_dir: Path) -> list[dict]:
    """The same predict with the model on the GPU, where there is one: torch under fp16 autocast ("cuda") and,
    where this onnxruntime has the CUDA provider, the fp32 ONNX tower on it ("cuda-onnx"). GFLOP/s only, no CPU
    floor."""
    import warnings

    from studio.models import create_scorer
    from studio.models.onnx_scoring import _provider_problem, cached_tower, onnxruntime_missing

    warnings.filterwarnings("ignore", message=".*random weights.*")
    scorer = create_scorer(spec, device="cuda")
    flops = tower_flops_on(scorer, "cuda")
    name = spec.split(":", 1)[1].split("/")[0] if spec.startswith("openclip") else spec
    models = {"cuda": scorer}
    if not onnxruntime_missing() and _provider_problem("cuda") is None:
        models["cuda-onnx"] = cached_tower(scorer, onnx_dir)
    rows = []
    for backend, model in models.items():
        wall, cpu = time_predict(_recognizer(scorer, model), reps)
        rows.append(
            {
                "model": name,
                "spec": spec,
                "backend": backend,
                "threads": 0,
                "gflop": flops / 1e9,
                "ms": wall,
                "cpu_ms": cpu,
                "rate": N_RAND * flops / (wall / 1000) / 1e9,
                "sgemm": float("nan"),
                "achieved": float("nan"),
            }
        )
    return rows


def scoring_rows(spec: str, photos: list[Path], onnx_dir: Path, folder: Path) -> list[dict]:
    """compute_scores (resize-then-shift, a fresh cache, one prompt) against the bare forward of the same model
    inputs, per back end: what scoring adds to the model's own work."""
    from studio.augment import RESIZE_FIRST
    from studio.imageio import read_image
    from studio.models import create_scorer
    from studio.models.onnx_scoring import onnxruntime_missing, with_backend
    from studio.models.preprocess import resize_first_inputs
    from studio.prompts import Prompt
    from studio.scoring.scores import COPY_BATCH, compute_scores

    scorer = create_scorer(spec, device="cpu")
    x = resize_first_inputs(scorer.preprocess, [read_image(p) for p in photos], N_RAND, 0.1)
    prompt = [Prompt("a photo of an open door", 1)]
    images = [(p.name, p) for p in photos]
    out = []
    backends = ["torch"] + ([] if onnxruntime_missing() else ["onnx"])
    for backend in backends:
        s = with_backend(scorer, backend, folder=onnx_dir)
        compute_scores(s, images[:1], prompt, folder / f"warm-{backend}", n_rand=1, order=RESIZE_FIRST)
        bare, full, bare_cpu, full_cpu, text_cpu = [], [], [], [], []
        for rep in range(2):  # best of two, interleaved, so a burst of other work hits both
            t, c = time.perf_counter(), time.process_time()
            for a in range(0, len(x), COPY_BATCH):  # the batches compute_scores makes
                s.embed_inputs(x[a : a + COPY_BATCH])
            bare.append(time.perf_counter() - t)
            bare_cpu.append(time.process_time() - c)
            # a fresh cache embeds the prompt too: model work, not scoring's own, so it is timed beside
            c = time.process_time()
            s.embed_texts([p.text for p in prompt])
            text_cpu.append(time.process_time() - c)
            t, c = time.perf_counter(), time.process_time()
            compute_scores(
                s, images, prompt, folder / f"cache-{backend}-{rep}", n_rand=N_RAND, order=RESIZE_FIRST
            )
            full.append(time.perf_counter() - t)
            full_cpu.append(time.process_time() - c)
        out.append(
            {
                "backend": backend,
                "copies": len(x),
                "bare": min(bare),
                "scores": min(full),
                "bare_cpu": min(bare_cpu),
                "text_cpu": min(text_cpu),
                "scores_cpu": min(full_cpu),
            }
        )
    return out


def int8_rows(spec: str, shots: list[Path], onnx_dir: Path, reps: int) -> list[dict]:
    """fp32 against int8 (dynamic and static, calibrated on `shots`) at one thread: predict time and, on the
    photos, the verdict agreement and largest |Δscore| of an ALL recognizer (studio.cli.int8_export.compare)."""
    from studio.augment import RESIZE_FIRST
    from studio.bench.recognizers import all_door_document
    from studio.cli.int8_export import compare
    from studio.imageio import read_image
    from studio.models import create_scorer, onnx_backend
    from studio.models.onnx_quant import METHODS, quantize_tower
    from studio.models.onnx_scoring import cached_tower
    from studio.models.preprocess import resize_first_inputs
    from studio.runtime import Recognizer
    from studio.runtime.scorers import apply_threads

    apply_threads(1)
    scorer = create_scorer(spec, device="cpu")
    fp32 = cached_tower(scorer, onnx_dir, threads=1)
    doc, _ = all_door_document(scorer, order=RESIZE_FIRST, n_rand=N_RAND)
    rgb = [read_image(p) for p in shots]
    ms, _ = time_predict(Recognizer.from_document(doc, scorer=fp32), reps)
    rows = [{"method": "fp32", "ms": ms, "speedup": 1.0, "agreement": 1.0, "delta": 0.0}]
    for method in METHODS:
        target = onnx_dir / f"int8-{method}-{scorer.weights_sha256[:16]}.onnx"
        calib = [resize_first_inputs(fp32.preprocess, rgb[i : i + 4], 1, 0.0) for i in range(0, len(rgb), 4)]
        quantize_tower(fp32.path, target, method, calib if method == "static" else None)
        int8 = onnx_backend.load(target, threads=1)
        ms8, _ = time_predict(Recognizer.from_document(doc, scorer=int8), reps)
        fig = compare(doc, fp32, int8, rgb)
        rows.append(
            {
                "method": f"int8 {method}",
                "ms": ms8,
                "speedup": ms / ms8,
                "agreement": fig["agreement"],
                "delta": fig.get("max_abs_dscore", fig.get("max_abs_dp", 0.0)),
            }
        )
    return rows


def photos(n: int) -> list[Path]:
    root = Path(os.environ.get("STUDIO_DATASETS") or "/work/shared/datasets") / "doordetect-states"
    found = sorted(root.glob("*/*/*.jpg"))
    return found[:: max(1, len(found) // n)][:n] if n else []


def print_table(rows: list[dict], out=sys.stdout) -> None:
    head = (
        f"{COLUMNS[0]:<16} {COLUMNS[1]:<7} {COLUMNS[2]:>3} {COLUMNS[3]:>10} {COLUMNS[4]:>10} {COLUMNS[5]:>8} "
        f"{COLUMNS[6]:>8} {COLUMNS[7]:>13} {COLUMNS[8]:>8}"
    )
    print(head, file=out)
    print("-" * len(head), file=out)
    for r in rows:
        print(
            f"{r['model']:<16} {r['backend']:<7} {r['threads']:>3} {r['gflop']:>10.3f} {r['ms']:>10.1f} "
            f"{r['cpu_ms']:>8.1f} {r['rate']:>8.1f} "
            + (
                f"{r['sgemm']:>13.1f} {r['achieved']:>7.0%}"
                if r["sgemm"] == r["sgemm"]
                else f"{'-':>13} {'-':>8}"
            ),
            file=out,
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m studio.bench.speed", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="tiny:itr only, few repetitions (the smoke test)"
    )
    parser.add_argument("--reps", type=int, help="timed predictions per row (median; default 3, --quick 2)")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="thread counts (default 1 2)")
    parser.add_argument(
        "--models", nargs="+", metavar="SPEC", help=f"model specs (default: {' '.join(FULL_MODELS)})"
    )
    parser.add_argument(
        "--photos", type=int, help="real photos scored beside the bare forward (default 4, --quick 1)"
    )
    parser.add_argument(
        "--scoring-model", metavar="SPEC", help="the model of the scoring lines (default ViT-B-32)"
    )
    parser.add_argument(
        "--int8-photos", type=int, help="real photos of the int8 agreement (default 12, --quick 2)"
    )
    args = parser.parse_args(argv)
    if any(t < 1 for t in args.threads):
        parser.error("--threads: counts of at least 1")
    models = args.models or (["tiny:itr"] if args.quick else list(FULL_MODELS))
    reps = args.reps or (2 if args.quick else 3)
    n_photos = args.photos if args.photos is not None else (1 if args.quick else 4)
    n_int8 = args.int8_photos if args.int8_photos is not None else (2 if args.quick else 12)
    scoring_spec = args.scoring_model or ("tiny:itr" if args.quick else FULL_MODELS[1])
    import torch

    load = os.getloadavg()[0]
    sgemm = {t: sgemm_gflops(t) for t in sorted(set(args.threads))}
    print(
        f"Speed at the machine's limit (RANDOM weights: times only), CPU, torch {torch.__version__}, "
        f"{os.cpu_count()} CPUs, load average {load:.1f} at the start, {time.strftime('%Y-%m-%d')}"
    )
    print(
        "sgemm floor (numpy float32 1024², best of 5): "
        + ", ".join(f"{t} thread{'s' if t > 1 else ''} {g:.1f} GFLOP/s" for t, g in sgemm.items())
    )
    print(
        f"predict = {N_RAND} copies of a 640×480 frame (resize-then-shift), median of {reps} after a warm-up; "
        "achieved = FLOPs ÷ wall time ÷ sgemm at the same thread count"
    )
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="studio-speed-") as tmp:
        onnx_dir = Path(os.environ.get("STUDIO_BENCH_ONNX") or Path(tmp) / "onnx")
        for spec in models:
            print(f"  measuring {spec} …", file=sys.stderr, flush=True)
            rows += predict_rows(spec, args.threads, reps, sgemm, onnx_dir)
        if torch.cuda.is_available():
            for spec in models:
                print(f"  measuring {spec} on the GPU …", file=sys.stderr, flush=True)
                rows += gpu_rows(spec, reps, onnx_dir)
        print_table(rows)
        for r in rows:
            if r["threads"] == 1 and r["model"] in ("ViT-B-32", "MobileCLIP2-S0"):
                verdict = "met" if r["achieved"] >= TARGET else "MISSED"
                print(f"target ≥ {TARGET:.0%} of sgemm at one thread, {r['model']} {r['backend']}: {verdict}")
        shots = photos(n_photos)
        if shots:
            from studio.runtime.scorers import apply_threads

            apply_threads(max(args.threads))
            print(f"  scoring {len(shots)} photos with {scoring_spec} …", file=sys.stderr, flush=True)
            sc = scoring_rows(scoring_spec, shots, onnx_dir, Path(tmp))
            print(
                f"compute_scores beside the bare forward, {scoring_spec}, {len(shots)} real photos × {N_RAND} copies, "
                f"{max(args.threads)} threads, best of 2 (goal ≤ {SCORING_GOAL:.2f}×):"
            )
            for s in sc:
                ratio = s["scores"] / s["bare"]
                # CPU: what a busy machine's waiting leaves out; the model's work is the image copies and the
                # prompt's text forward a fresh cache also runs
                cpu_ratio = s["scores_cpu"] / (s["bare_cpu"] + s["text_cpu"])
                print(
                    f"  {s['backend']:<6} bare forward {s['bare']:.2f} s, compute_scores {s['scores']:.2f} s: "
                    f"{ratio:.2f}× wall ({'met' if ratio <= SCORING_GOAL else 'MISSED'}); CPU: image forward "
                    f"{s['bare_cpu']:.2f} s + text forward {s['text_cpu']:.2f} s against compute_scores "
                    f"{s['scores_cpu']:.2f} s: {cpu_ratio:.2f}× ({'met' if cpu_ratio <= SCORING_GOAL else 'MISSED'})"
                )
            int8_spec = args.scoring_model or scoring_spec
            many = photos(n_int8)
            print(f"  int8 against fp32, {int8_spec} …", file=sys.stderr, flush=True)
            q = int8_rows(int8_spec, many, onnx_dir, reps)
            print(
                f"int8 against fp32 (onnxruntime, 1 thread), {int8_spec}: predict ms (median of {reps}), speed-up "
                f"(target ≥ {INT8_TARGET:g}×), and on {len(many)} real photos the ALL recognizer's verdict "
                "agreement with fp32 and its largest |Δscore|:"
            )
            for r in q:
                print(
                    f"  {r['method']:<13} {r['ms']:>9.1f} ms {r['speedup']:>5.2f}× agreement {r['agreement']:>6.1%} "
                    f"max |Δscore| {r['delta']:.4f}"
                )
        else:
            print("no real photos found (set STUDIO_DATASETS): the scoring and int8 lines are skipped")
    print(f"load average at the end {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
