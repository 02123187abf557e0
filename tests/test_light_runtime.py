"""The light runtime (issue 13): the resize-then-shift order and the ONNX image tower run without torch.

- Scoring and the runtime share studio.models.preprocess.resize_first_inputs, so a resize-first recognizer scores
  a training image exactly as the score matrices did (bit-equal embeddings), ITR and VQA.
- The score cache keys the two orders apart; recognizers of the old order keep the torch path (the goldens).
- `studio export --onnx` writes the tower beside the JSON; Recognizer.load runs it with onnxruntime (asked for,
  or where torch is absent: a child interpreter where importing torch fails) with p within 1e-4 of torch on the
  real photos; a changed .onnx file is refused.
- How far the two orders' model INPUT tensors lie apart on the real photos (printed; weights are random here, so
  embedding distances would say nothing).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from studio import recognizer as rec
from studio.augment import (
    REDUCE_FIRST,
    RESIZE_FIRST,
    RESIZE_ORDERS,
    SHIFT_FIRST,
    apply_shift,
    copy_settings,
    shift_offsets,
)
from studio.imageio import content_hash, read_image
from studio.models.preprocess import ImagePreprocess, resize_first_inputs
from studio.scoring.scores import compute_scores
from tests import fixtures_models
from tests.fixtures_models import counting, random_images

tiny_itr = fixtures_models.tiny_itr
tiny_vqa = fixtures_models.tiny_vqa
REPO = Path(__file__).resolve().parents[1]
N_RAND = 5
#: open_clip ViT-B-32's preprocess_cfg (openai): what the real model would apply
VIT_B_32 = ImagePreprocess(
    224, 224, "shortest", (0.48145466, 0.4578275, 0.40821073), (0.26862954, 0.26130258, 0.27577711), "bicubic"
)


def _photos(datasets_dir: Path, n: int = 3) -> list[Path]:
    root = datasets_dir / "doordetect-states" / "room_door"
    return sorted((root / "open").glob("*.jpg"))[:n] + sorted((root / "closed").glob("*.jpg"))[:n]


def _prompts():
    from studio.prompts import expand

    return expand(["{, the photo of} {, a, the} [open, closed] door"])


@pytest.mark.parametrize("order", RESIZE_ORDERS)
def test_resize_first_itr_scores_are_what_the_runtime_computes(tiny_itr, datasets_dir, tmp_path, order):
    from studio import runtime

    photos = _photos(datasets_dir, 2)
    images = [(p.name, p) for p in photos] + [("arr", random_images(1, size=(300, 200))[0])]
    scores = compute_scores(tiny_itr, images, _prompts(), tmp_path / "c", n_rand=N_RAND, order=order)
    rgb = [read_image(p) for p in photos] + [images[-1][1]]
    with counting(tiny_itr.model.visual) as (vis,):
        emb = runtime.image_embeddings(tiny_itr, rgb, N_RAND, 0.1, order)
    # one batched forward for all copies of all images, in chunks of the scorer's batch size only
    assert vis.rows == len(rgb) * N_RAND and vis.calls == -(-vis.rows // tiny_itr.batch_size)
    np.testing.assert_array_equal(emb, scores.embeddings)
    # and not the old order's copies
    old = runtime.image_embeddings(tiny_itr, rgb, N_RAND, 0.1, SHIFT_FIRST)
    assert np.abs(old - emb).max() > 1e-4


@pytest.mark.parametrize("order", RESIZE_ORDERS)
def test_resize_first_vqa_answers_are_what_the_runtime_computes(tiny_vqa, tmp_path, order):
    from studio import runtime

    imgs = random_images(2, seed=3, size=(40, 56))
    prompts = _prompts()[:3]
    scores = compute_scores(
        tiny_vqa,
        [(str(i), im) for i, im in enumerate(imgs)],
        prompts,
        tmp_path / "c",
        n_rand=3,
        order=order,
    )
    parsed = runtime.parsed_answers(tiny_vqa, imgs, 3, 0.1, order, [p.text for p in prompts])
    got = [[parsed[i * 3 + k][j] for k in range(3)] for i in range(2) for j in range(3)]
    want = [[tiny_vqa_parse(t) for t in scores.answers[i][j]] for i in range(2) for j in range(3)]
    assert got == want


def tiny_vqa_parse(text: str) -> str:
    from studio.models import parse_answer

    return parse_answer(text)


def test_the_cache_keeps_the_orders_apart(tiny_itr, tmp_path):
    cache = tmp_path / "cache"
    images = [("a", random_images(1, size=(120, 160))[0])]  # big enough to be halved for tiny:itr's 32×42
    assert copy_settings(0.1) == "rgbshift-v1-0.1"  # the old key: existing caches stay valid
    assert (
        copy_settings(0.1, RESIZE_FIRST) == "rgbshift-v1-0.1-resize-then-shift"
    )  # and the resize-first ones
    assert len({copy_settings(0.1, o) for o in (SHIFT_FIRST, *RESIZE_ORDERS)}) == 3
    first = compute_scores(tiny_itr, images, _prompts(), cache, n_rand=2, order=RESIZE_FIRST)
    with counting(tiny_itr.model.visual) as (vis,):
        other = compute_scores(tiny_itr, images, _prompts(), cache, n_rand=2, order=SHIFT_FIRST)
    assert vis.rows == 2  # nothing of the resize-first entries was taken for the shift-first copies
    assert np.abs(first.embeddings - other.embeddings).max() > 1e-4
    with counting(tiny_itr.model.visual) as (vis,):
        again = compute_scores(tiny_itr, images, _prompts(), cache, n_rand=2, order=RESIZE_FIRST)
    assert vis.rows == 0 and np.array_equal(again.embeddings, first.embeddings)
    with counting(tiny_itr.model.visual) as (vis,):
        reduced = compute_scores(tiny_itr, images, _prompts(), cache, n_rand=2, order=REDUCE_FIRST)
    assert vis.rows == 2, "nothing of the resize-then-shift entries was taken for the halved copies"
    assert np.abs(first.embeddings - reduced.embeddings).max() > 1e-4


def test_resize_first_seeds_by_the_small_image_and_pins_the_interpolation():
    big = np.zeros((480, 640, 3), np.uint8)
    big[:, :320] = 200
    small = VIT_B_32.geometry_uint8(big)
    assert small.shape == (224, 224, 3) and small.dtype == np.uint8
    x = resize_first_inputs(VIT_B_32, [big], 3, 0.1)
    offs = shift_offsets(content_hash(small), 3, 0.1).astype(np.float32)
    # copy k of a flat black patch is exactly (clip(0 + offset) − mean) / std
    want = (np.clip(offs, 0, 1) - np.float32(VIT_B_32.mean)) / np.float32(VIT_B_32.std)
    np.testing.assert_allclose(x[:, :, 5, 220], want, rtol=0, atol=1e-6)
    contract = VIT_B_32.contract(RESIZE_FIRST)
    assert (
        contract["order"] == RESIZE_FIRST and contract["interpolation"] == "area-to-shrink-cubic-to-enlarge"
    )
    assert "order" not in VIT_B_32.contract()  # the cache identity's contract does not move


def test_model_inputs_of_the_two_orders_on_the_real_photos(datasets_dir, capsys):
    """Same offsets in both orders, so only the order (and OpenCV against torch's resize) differs; the figure is
    in the model's input units (std of a channel), where one grey level is about 0.015."""
    rows = []
    for path in _photos(datasets_dir, 4):
        rgb = read_image(path)
        offs = shift_offsets(content_hash(rgb), N_RAND, 0.1)
        old = VIT_B_32.batch([apply_shift(rgb, o) for o in offs]).numpy()
        from studio.augment import shifted_stack_chw

        new = VIT_B_32.normalise(shifted_stack_chw(VIT_B_32.geometry_uint8(rgb), offs))
        d = np.abs(old - new)
        rows.append((d.mean(), np.percentile(d, 99), d.max()))
    mean, p99, worst = (float(np.mean([r[i] for r in rows])) for i in range(3))
    with capsys.disabled():
        print(
            f"\nmodel inputs, shift-then-resize vs resize-then-shift, ViT-B-32 preprocessing, {len(rows)} real "
            f"photos × {N_RAND} copies: mean |Δ| {mean:.4f}, 99th percentile {p99:.3f}, max {worst:.3f} (std units)"
        )
    assert mean < 0.03 and p99 < 0.2  # a fraction of a grey level on average; edges and clipping differ most


# --- ONNX ---------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def exported(tmp_path_factory, _private_cache):
    """A tiny:itr ALL recognizer written by `studio export --onnx` (one export for the module: it takes seconds)."""
    from studio.cli import main
    from studio.project import create_project

    root = tmp_path_factory.mktemp("onnx")
    project = create_project(root / "door", template="room", model="tiny:itr")
    out = root / "door.json"
    assert main(["export", str(project.root), "-o", str(out), "--setting", "all", "--onnx"]) == 0
    return out


def test_export_onnx_writes_the_tower_beside_the_json_with_its_sha256(exported):
    from studio.models.onnx_backend import file_sha256

    doc = rec.load_document(exported)
    # a new project's order: the halving one (studio.project.format.NEW_PROJECT_ORDER)
    assert doc["schema_version"] == rec.SCHEMA_VERSION and doc["preprocess"]["order"] == REDUCE_FIRST
    assert doc["onnx"] == {"file": "door.onnx", "sha256": file_sha256(exported.with_suffix(".onnx"))}


def test_onnx_predict_on_cuda_without_the_cuda_provider_says_what_is_missing(exported):
    import onnxruntime as ort

    from studio import runtime
    from studio.recognizer.format import RecognizerError

    if "CUDAExecutionProvider" in ort.get_available_providers():
        pytest.skip("this onnxruntime has the CUDA provider: the bench's GPU rows run it")
    with pytest.raises(RecognizerError, match="no CUDAExecutionProvider.*onnxruntime-gpu"):
        runtime.Recognizer.load(exported, backend="onnx", device="cuda")
    with pytest.raises(RecognizerError, match="expected cpu, cuda or cuda:N"):
        runtime.Recognizer.load(exported, backend="onnx", device="gpu0")
    assert runtime.Recognizer.load(exported, backend="onnx", device="cpu").scorer.device == "cpu"


def test_onnx_backend_predicts_what_torch_predicts_on_the_real_photos(exported, tiny_itr, datasets_dir):
    from studio import decision as dec
    from studio.runtime import Recognizer

    photos = [str(p) for p in _photos(datasets_dir)]
    # ALL from the templates has no calibration: plant one (beside the same .onnx file), so p is compared too
    doc = json.loads(exported.read_text())
    a = Recognizer.load(exported, backend="torch", device="cpu").scores(photos)
    slope = 2.0 / float(np.max(np.abs(np.asarray(a) - doc["decision"]["threshold"])))  # p in [0.12, 0.88]
    doc["calibration"] = dec.Calibration(slope, n=20).to_json()
    doc["abstain"] = dec.Abstain(
        0.05, met=False, error=0.0, coverage=0.8, n=20, bound=0.2, confidence=0.9
    ).to_json()
    calibrated = exported.with_name("door-calibrated.json")
    calibrated.write_text(json.dumps(doc))
    torch_r = Recognizer.load(calibrated, backend="torch", device="cpu")
    onnx_r = Recognizer.load(calibrated, backend="onnx")
    assert type(onnx_r.scorer).__name__ == "OnnxITRScorer"
    assert onnx_r.scorer.weights_sha256 == tiny_itr.weights_sha256  # the checkpoint it was exported from
    a, b = torch_r.scores(photos), onnx_r.scores(photos)
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-5)
    torch_p, onnx_p = torch_r.predict_batch(photos), onnx_r.predict_batch(photos)
    assert all(p.p is not None and q.p is not None for p, q in zip(torch_p, onnx_p, strict=True))
    assert 0.1 < min(p.p for p in torch_p) and max(p.p for p in torch_p) < 0.9  # not saturated: p can differ
    for p, q in zip(torch_p, onnx_p, strict=True):
        assert abs(q.p - p.p) < 1e-4
        if abs(abs(p.p - 0.5) - 0.05) > 1e-4 and abs(p.margin) > 1e-5:  # not on the band's edge
            assert (q.label, q.unsure) == (p.label, p.unsure)


def test_a_changed_onnx_file_is_refused(exported, tmp_path):
    from studio.runtime import Recognizer

    for f in (exported, exported.with_suffix(".onnx")):
        shutil.copy(f, tmp_path / f.name)
    with open(tmp_path / "door.onnx", "ab") as fh:
        fh.write(b"\0")
    with pytest.raises(rec.RecognizerError, match="differs from the recognizer's onnx.sha256"):
        Recognizer.load(tmp_path / "door.json", backend="onnx")
    (tmp_path / "door.onnx").unlink()
    with pytest.raises(rec.RecognizerError, match="door.onnx is missing"):
        Recognizer.load(tmp_path / "door.json", backend="onnx")


def test_onnx_needs_an_itr_resize_first_recognizer(exported, tiny_itr, tmp_path):
    from studio.runtime import Recognizer

    doc = rec.load_document(exported)
    old = {**doc, "preprocess": {**doc["preprocess"], **tiny_itr.preprocess_contract(SHIFT_FIRST)}}
    with pytest.raises(
        rec.RecognizerError, match="'onnx' is for ITR recognizers of order 'resize-then-shift'"
    ):
        rec.validate(old)
    old.pop("onnx")
    path = rec.save(old, tmp_path / "old.json")
    with pytest.raises(rec.RecognizerError, match="backend 'onnx' needs an ONNX image tower"):
        Recognizer.load(path, backend="onnx")
    with pytest.raises(rec.RecognizerError, match="backend must be one of torch, onnx"):
        Recognizer.load(path, backend="tensorrt")


CHILD = r"""
import json, sys

class Blocker:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("torch", "torchvision", "open_clip", "transformers", "viser", "deap", "diskcache"):
            raise ImportError(f"{name} is blocked: the ONNX runtime must not need it")
        return None

sys.meta_path.insert(0, Blocker())
try:
    import torch
except ImportError:
    pass
else:
    raise SystemExit("blocker failed for torch")
from studio.runtime import Recognizer, RecognizerSet

job = json.loads(sys.argv[1])
r = Recognizer.load(job["recognizer"])  # no backend named: torch is absent, so the ONNX tower
preds = r.predict_batch(job["photos"])
together = RecognizerSet.load([job["recognizer"]]).predict_batch(job["photos"])
out = {
    "backend": type(r.scorer).__name__,
    "scores": [p.score for p in preds],
    "p": [p.p for p in preds],
    "set": [next(iter(t.values())).score for t in together],
    "modules": sorted(m for m in sys.modules if m.split(".")[0] in ("torch", "open_clip", "transformers")),
}
print("RESULT " + json.dumps(out))
"""


def test_onnx_recognizer_runs_where_importing_torch_fails(exported, datasets_dir):
    from studio.runtime import Recognizer

    photos = [str(p) for p in _photos(datasets_dir, 2)]
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, json.dumps({"recognizer": str(exported), "photos": photos})],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPO,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads([ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")][-1][7:])
    assert out["backend"] == "OnnxITRScorer" and out["modules"] == []
    want = Recognizer.load(exported, backend="torch", device="cpu").scores(photos)
    np.testing.assert_allclose(out["scores"], want, rtol=0, atol=1e-5)
    np.testing.assert_allclose(out["set"], out["scores"], rtol=0, atol=1e-7)


@pytest.mark.slow
@pytest.mark.models
def test_onnx_vit_b_32_with_random_weights_matches_torch(tmp_path, datasets_dir):
    """The full-size architecture through the real checkpoint path: p within 1e-4 of torch on the real photos."""
    from studio.bench.light import vit_b_32_random
    from studio.models import onnx_backend
    from studio.models.onnx_export import export_image_tower

    scorer = vit_b_32_random(tmp_path)
    files = export_image_tower(scorer, tmp_path / "vit.onnx")
    tower = onnx_backend.load(tmp_path / "vit.onnx", expect_sha256=files["sha256"])
    assert tower.weights_sha256 == scorer.weights_sha256
    rgb = [read_image(p) for p in _photos(datasets_dir, 2)]
    x = resize_first_inputs(scorer.preprocess, rgb, N_RAND, 0.1)
    a, b = scorer.embed_inputs(x), tower.embed_inputs(x)
    assert np.abs(a - b).max() < 1e-4
    # p of a recognizer with a steep calibration (slope 100): the score is a mean of dot products with a unit
    # direction, so |Δscore| ≤ max |Δv| and |Δp| ≤ 25 |Δscore|
    d = np.random.default_rng(0).normal(size=a.shape[1]).astype(np.float32)
    d /= np.linalg.norm(d)
    sa, sb = (a.reshape(len(rgb), N_RAND, -1) @ d).mean(1), (b.reshape(len(rgb), N_RAND, -1) @ d).mean(1)
    pa, pb = 1 / (1 + np.exp(-100 * sa)), 1 / (1 + np.exp(-100 * sb))
    assert np.abs(pa - pb).max() < 1e-4
