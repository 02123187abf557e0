"""The light runtime (issue 13), in one run: what each augmentation order costs beyond the model forward on a
640×480 frame (tiny:itr, parts printed; the goal is the halving order's, new projects' default), the scorer against the bare forward on the same copies for a full-size
architecture (open_clip ViT-B-32, RANDOM weights saved to a file and loaded through the real checkpoint path), and
`predict` on that model through torch and through its exported ONNX tower (onnxruntime).

Random weights: only times mean anything. `python -m studio.bench.light` (part of `make bench`).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

OVERHEAD_GOAL_MS = 1.0  # issue 32: the runtime beyond the forward under 1 ms (was 2)
SCORING_GOAL = 1.10  # scoring within 10 % of the bare forward
N_RAND = 5


def _ms(xs: list[float]) -> float:
    return 1000.0 * statistics.median(xs)


def _frame(seed: int, h: int = 480, w: int = 640) -> np.ndarray:
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w]
    base = np.stack([x / w, y / h, (x + y) / (w + h)], axis=-1) * 200
    return np.clip(base + rng.normal(0, 20, (h, w, 3)), 0, 255).astype(np.uint8)


def vit_b_32_random(folder: Path, device: str = "cpu"):
    """open_clip ViT-B-32 with random weights (seed 0) saved as a checkpoint file, loaded by its spec."""
    import open_clip
    import torch
    from safetensors.torch import save_file

    from studio.models import create_scorer

    path = Path(folder) / "vit-b-32-random.safetensors"
    if not path.is_file():
        torch.manual_seed(0)
        model = open_clip.create_model("ViT-B-32", pretrained=None)
        save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(path))
    return create_scorer(f"openclip:ViT-B-32/{path}", device=device)


def _recognizer(scorer, folder: Path, order: str, name: str) -> Path:
    from studio import recognizer as rec
    from studio.bench.recognizers import all_door_document

    doc, _ = all_door_document(scorer, order=order, n_rand=N_RAND)
    return rec.save(doc, folder / f"{name}.json")


class _Fwd:
    """Wall time inside a module's forward (hooks on the real module)."""

    def __init__(self, module):
        self.total, self._t = 0.0, 0.0
        self.cpu, self._c = 0.0, 0.0  # this thread's CPU time in the forward (the pool's threads not counted)
        module.register_forward_pre_hook(lambda *_: self._start())
        module.register_forward_hook(lambda *_: self._stop())

    def _start(self) -> None:
        self._t, self._c = time.perf_counter(), time.thread_time()

    def _stop(self) -> None:
        self.total += time.perf_counter() - self._t
        self.cpu += time.thread_time() - self._c

    def take(self) -> float:
        t, self.total = self.total, 0.0
        return t

    def take_cpu(self) -> float:
        c, self.cpu = self.cpu, 0.0
        return c


def overhead(reps: int, folder: Path) -> dict:
    """Predict − forward for each order on tiny:itr at 640×480, and the parts of each."""
    from studio import runtime
    from studio.augment import ORDERS, resizes_first, shift_offsets, shifted_stack, shifted_stack_chw
    from studio.imageio import content_hash
    from studio.models import create_scorer

    scorer = create_scorer("tiny:itr", device="cpu")
    fwd = _Fwd(scorer.model.visual)
    recs = {o: runtime.Recognizer.load(_recognizer(scorer, folder, o, o), scorer=scorer) for o in ORDERS}
    frames = [_frame(s) for s in range(reps + 5)]
    for f in frames[:5]:
        for r in recs.values():
            r.predict(f)
    out = {}
    pre = scorer.preprocess
    for order, r in recs.items():
        rest, rest_cpu, parts = [], [], {"hash": [], "resize": [], "shift": [], "normalise": []}
        for f in frames[5:]:
            fwd.take(), fwd.take_cpu()
            t0, c0 = time.perf_counter(), time.thread_time()
            r.predict(f)
            rest.append(time.perf_counter() - t0 - fwd.take())
            # this thread's CPU outside the forward: what the runtime itself costs, whatever else holds the CPU
            rest_cpu.append(time.thread_time() - c0 - fwd.take_cpu())
            t0 = time.perf_counter()
            if resizes_first(order):
                small = pre.geometry_uint8(f, order)
                t1 = time.perf_counter()
                h = content_hash(small)
                t2 = time.perf_counter()
                x = shifted_stack_chw(small, shift_offsets(h, N_RAND, r.max_shift))
                t3 = time.perf_counter()
                pre.normalise(x)
                t4 = time.perf_counter()
                parts["resize"].append(t1 - t0)
                parts["hash"].append(t2 - t1)
                parts["shift"].append(t3 - t2)
                parts["normalise"].append(t4 - t3)
            else:
                h = content_hash(f)
                t1 = time.perf_counter()
                cp = shifted_stack(f, shift_offsets(h, N_RAND, r.max_shift))
                t2 = time.perf_counter()
                pre.batch(list(cp))  # resize and normalise per copy, in torch
                t3 = time.perf_counter()
                parts["hash"].append(t1 - t0)
                parts["shift"].append(t2 - t1)
                parts["resize"].append(t3 - t2)  # the resize with the normalisation
                parts["normalise"].append(0.0)
        out[order] = {"rest": _ms(rest), "rest_cpu": _ms(rest_cpu), **{k: _ms(v) for k, v in parts.items()}}
    return out


def resize_kernel(reps: int) -> dict:
    """The geometry of one 640×480 frame to tiny:itr's and ViT-B-32's sizes in the two resize-first orders:
    resize-then-shift's OpenCV area resize by a fractional factor (its generic, scalar path) against the halving
    order's exact halvings and bilinear rest; and an integer-factor area resize alone (OpenCV's fast path,
    320×240) for scale."""
    import cv2

    from studio.augment import REDUCE_FIRST, RESIZE_FIRST
    from studio.models.preprocess import ImagePreprocess

    f = _frame(7)
    sizes = {
        "tiny:itr": ImagePreprocess(32, 32, "shortest", (0.5,) * 3, (0.5,) * 3, "bicubic"),
        "ViT-B-32": ImagePreprocess(224, 224, "shortest", (0.5,) * 3, (0.5,) * 3, "bicubic"),
    }
    out = {}
    for name, pre in sizes.items():
        for order in (RESIZE_FIRST, REDUCE_FIRST):
            out[(name, order)] = _ms(
                [_cpu(lambda p=pre, o=order: p.geometry_uint8(f, o)) for _ in range(reps)]
            )
    out["integer 2×"] = _ms(
        [_cpu(lambda: cv2.resize(f, (320, 240), interpolation=cv2.INTER_AREA)) for _ in range(reps)]
    )
    return out


def _cpu(fn) -> float:
    t = time.thread_time()
    fn()
    return time.thread_time() - t


def scoring_vs_forward(photos: list[Path], folder: Path) -> dict:
    """compute_scores (both orders, fresh caches, one prompt) against the bare forward on the same copies."""
    import torch

    from studio.augment import RESIZE_FIRST, SHIFT_FIRST
    from studio.imageio import read_image
    from studio.models.preprocess import resize_first_inputs
    from studio.prompts import Prompt
    from studio.scoring.scores import compute_scores

    scorer = vit_b_32_random(folder)
    rgb = [read_image(p) for p in photos]
    x = torch.from_numpy(resize_first_inputs(scorer.preprocess, rgb, N_RAND, 0.1))
    prompt = [Prompt("a photo of an open door", 1)]
    compute_scores(scorer, [("w", rgb[0])], prompt, folder / "warm", n_rand=1, order=RESIZE_FIRST)
    out: dict = {"bare": [], "copies": len(x), RESIZE_FIRST: [], SHIFT_FIRST: []}
    images = [(p.name, p) for p in photos]
    for rep in range(2):  # the best of two each, interleaved, so a burst of other work on the CPU hits both
        with torch.inference_mode():
            t0 = time.perf_counter()
            for a in range(0, len(x), scorer.batch_size):
                scorer.model.encode_image(x[a : a + scorer.batch_size])
            out["bare"].append(time.perf_counter() - t0)
        for order in (RESIZE_FIRST, SHIFT_FIRST):
            t0 = time.perf_counter()
            compute_scores(
                scorer, images, prompt, folder / f"cache-{order}-{rep}", n_rand=N_RAND, order=order
            )
            out[order].append(time.perf_counter() - t0)
    out = {k: min(v) if isinstance(v, list) else v for k, v in out.items()}
    out["scorer"] = scorer
    return out


def predict_torch_vs_onnx(scorer, folder: Path, reps: int) -> dict:
    from studio import recognizer as rec
    from studio import runtime
    from studio.augment import RESIZE_FIRST
    from studio.tuning.onnx_checks import attach_beside

    path = _recognizer(scorer, folder, RESIZE_FIRST, "vit")
    t0 = time.perf_counter()
    doc = attach_beside(rec.load_document(path), scorer, path)
    export_s = time.perf_counter() - t0
    rec.save(doc, path)
    out = {"export": export_s}
    frames = [_frame(100 + s) for s in range(reps + 1)]
    for backend in ("torch", "onnx"):
        r = runtime.Recognizer.load(path, scorer=scorer if backend == "torch" else None, backend=backend)
        r.predict(frames[0])
        ts = []
        for f in frames[1:]:
            t = time.perf_counter()
            r.predict(f)
            ts.append(time.perf_counter() - t)
        out[backend] = _ms(ts)
    return out


def _photos(n: int) -> list[Path]:
    root = Path(
        os.environ.get("STUDIO_DATASETS") or Path(__file__).resolve().parents[3] / "shared" / "datasets"
    )
    found = sorted((root / "doordetect-states" / "room_door").glob("*/*.jpg"))
    if not found:
        found = sorted(Path("/work/shared/datasets/doordetect-states/room_door").glob("*/*.jpg"))
    return found[:: max(1, len(found) // n)][:n]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m studio.bench.light", description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=20, help="timed predictions per order (tiny:itr)")
    parser.add_argument("--photos", type=int, default=4, help="real photos scored with ViT-B-32 (× 5 copies)")
    parser.add_argument("--predict-reps", type=int, default=5, help="timed ViT-B-32 predictions per backend")
    parser.add_argument("--skip-full", action="store_true", help="only the tiny:itr overhead table")
    args = parser.parse_args(argv)
    import torch

    from studio.augment import ORDERS, REDUCE_FIRST, RESIZE_FIRST, SHIFT_FIRST

    print(
        f"Light runtime (RANDOM weights: only times mean anything), CPU, torch {torch.__version__} with "
        f"{torch.get_num_threads()} threads, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        ov = overhead(args.reps, folder)
        print(f"overhead beyond the forward, tiny:itr, 640×480, {N_RAND} copies, median of {args.reps} (ms):")
        print(
            f"{'order':>24} {'total':>7} {'CPU':>6} | {'hash':>6} {'resize':>7} {'shift':>6} {'normalise':>9}"
        )
        for order in ORDERS:
            o = ov[order]
            print(
                f"{order:>24} {o['rest']:>7.2f} {o['rest_cpu']:>6.2f} | {o['hash']:>6.2f} {o['resize']:>7.2f} "
                f"{o['shift']:>6.2f} {o['normalise']:>9.2f}"
            )
        new, new_cpu = ov[REDUCE_FIRST]["rest"], ov[REDUCE_FIRST]["rest_cpu"]
        print(
            f"overhead {REDUCE_FIRST} (new projects): {new:.2f} ms wall, {new_cpu:.2f} ms this thread's CPU "
            f"(goal < {OVERHEAD_GOAL_MS:g} ms: {'met' if new < OVERHEAD_GOAL_MS else f'MISSED, {new:.2f} ms'}); "
            f"{RESIZE_FIRST}: {ov[RESIZE_FIRST]['rest']:.2f} ms; {SHIFT_FIRST}: {ov[SHIFT_FIRST]['rest']:.2f} ms"
        )
        rk = resize_kernel(max(args.reps, 20))
        print(
            "the geometry alone, 640×480 → each model's input (this thread's CPU ms, median): "
            + "; ".join(
                f"{name} {rk[(name, RESIZE_FIRST)]:.2f} ({RESIZE_FIRST}) → {rk[(name, REDUCE_FIRST)]:.2f} "
                f"({REDUCE_FIRST})"
                for name in ("tiny:itr", "ViT-B-32")
            )
            + f"; an integer-factor area alone (→ 320×240) {rk['integer 2×']:.2f}"
        )
        if args.skip_full:
            return 0
        photos = _photos(args.photos)
        if not photos:
            print("no real photos found (set STUDIO_DATASETS): ViT-B-32 lines skipped")
            return 0
        sc = scoring_vs_forward(photos, folder)
        ratio = sc[RESIZE_FIRST] / sc["bare"]
        print(
            f"ViT-B-32 (random weights), {len(photos)} real photos × {N_RAND} copies = {sc['copies']}, best of 2: bare forward "
            f"{sc['bare']:.2f} s; compute_scores {RESIZE_FIRST} {sc[RESIZE_FIRST]:.2f} s ({ratio:.2f}×), "
            f"{SHIFT_FIRST} {sc[SHIFT_FIRST]:.2f} s ({sc[SHIFT_FIRST] / sc['bare']:.2f}×)"
        )
        print(
            f"scoring vs bare forward: {ratio:.2f}× (goal ≤ {SCORING_GOAL:.2f}×: "
            f"{'met' if ratio <= SCORING_GOAL else f'MISSED, {ratio:.2f}×'})"
        )
        pr = predict_torch_vs_onnx(sc["scorer"], folder, args.predict_reps)
        print(
            f"predict ViT-B-32, one 640×480 frame × {N_RAND} copies, median of {args.predict_reps}: torch "
            f"{pr['torch']:.0f} ms, onnxruntime {pr['onnx']:.0f} ms (ONNX export took {pr['export']:.0f} s)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
