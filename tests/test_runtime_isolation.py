"""The robot's runtime without the studio's extras: a fresh interpreter where importing viser, deap or diskcache
raises ImportError loads a tiny:itr recognizer, predicts, and gives the scores that tuning's cached matrices give.

The parity is checked against studio.scoring.scores (real diskcache, in this process): ITRScores.b folded with the same
weights, Σ p_i w_i b_ij / Σ w_i, must equal the runtime's mean over copies of v·d to 1e-5. The runtime must run the
vision tower on exactly N_V × N_rand images and the text tower never, whatever the number of prompts.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from studio import recognizer as rec
from studio.prompts import expand
from studio.scoring.scores import compute_scores
from studio.tuning import freeze

REPO = Path(__file__).resolve().parents[1]
DATASETS = Path(os.environ.get("STUDIO_DATASETS") or REPO.parent / "shared" / "datasets")  # as conftest.py
TEMPLATE = "{, the photo of} {, a, the, this, that} [open, closed] door"  # 20 prompts
N_RAND = 5

CHILD = r"""
import json, sys
BLOCKED = {"viser", "deap", "diskcache"}

class Blocker:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{name} is blocked: the runtime must not need it")
        return None

sys.meta_path.insert(0, Blocker())
for name in BLOCKED:  # the blocker really blocks
    try:
        __import__(name)
    except ImportError:
        pass
    else:
        raise SystemExit(f"blocker failed for {name}")

import numpy as np
from studio.runtime import Recognizer, RecognizerSet

job = json.loads(sys.argv[1])
loaded = {}
for name, path in job["recognizers"].items():
    loaded[name] = Recognizer.load(path, device="cpu")
rs = RecognizerSet.load(job["recognizers"], device="cpu")
out = {}
for set_name, spec in job["sets"].items():
    images = list(np.load(spec["images"])["images"]) if spec.get("images") else spec["paths"]
    res = {}
    for name, r in loaded.items():
        counts = {"vision": 0, "text": 0}
        def vision(_m, args):
            counts["vision"] += int(args[0].shape[0])
        def text(_m, args):
            counts["text"] += 1
        hv = r.scorer.model.visual.register_forward_pre_hook(vision)
        ht = r.scorer.model.transformer.register_forward_pre_hook(text)
        preds = r.predict_batch(images)
        hv.remove(); ht.remove()
        res[name] = {"scores": [p.score for p in preds], "labels": [p.label for p in preds], "counts": counts}
    counts = {"vision": 0}
    scorer = next(iter(rs.recognizers.values())).scorer
    def vision(_m, args):
        counts["vision"] += int(args[0].shape[0])
    hv = scorer.model.visual.register_forward_pre_hook(vision)
    together = rs.predict_batch(images)
    hv.remove()
    res["_set"] = {"counts": counts, "scores": {n: [t[n].score for t in together] for n in job["recognizers"]}}
    out[set_name] = res
out["_modules"] = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
print("RESULT " + json.dumps(out))
"""


def frames(n: int = 6, h: int = 36, w: int = 48) -> np.ndarray:
    rng = np.random.default_rng(11)
    y, x = np.mgrid[0:h, 0:w]
    out = []
    for i in range(n):
        base = np.stack([x / w, y / h, ((x * (i + 2) + 3 * y) % w) / w], axis=-1) * 255
        out.append(np.clip(base + rng.normal(0, 30, (h, w, 3)), 0, 255).astype(np.uint8))
    return np.stack(out)


def _recognizers(scorer, tmp_path: Path) -> tuple[dict[str, str], dict[str, np.ndarray], list]:
    """A 20-prompt and a 2-prompt recognizer, with their weights (for folding the matrices by hand)."""
    prompts = expand([TEMPLATE])
    rng = np.random.default_rng(4)
    settings = {
        "many": (prompts, rng.uniform(0, 1, len(prompts))),
        "pair": (prompts[:2], np.array([0.7, 0.4])),
    }
    paths, weights = {}, {}
    for name, (ps, w) in settings.items():
        doc = freeze.build(
            kind="itr",
            prompts=ps,
            weights=w,
            states=("open", "closed"),
            spec=scorer.spec,
            weights_sha256=scorer.weights_sha256,
            preprocess=scorer.preprocess_contract(),
            card=freeze.model_card(spec=scorer.spec, setting="opt", project="door"),
            text_embeddings=scorer.embed_texts([p.text for p in ps]),
            n_rand=N_RAND,
        )
        paths[name] = str(rec.save(doc, tmp_path / f"{name}.json"))
        full = np.zeros(len(prompts))
        full[: len(w)] = w
        weights[name] = full
    return paths, weights, prompts


def _run_child(job: dict) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, json.dumps(job)],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPO,
        timeout=300,
    )
    assert proc.returncode == 0, f"the blocked runtime failed:\n{proc.stderr[-3000:]}"
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert line, f"no result from the child:\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
    return json.loads(line[-1][len("RESULT ") :])


def _check(result: dict, scores, weights: dict[str, np.ndarray], n_images: int) -> None:
    p = np.array([pr.polarity for pr in scores.prompts])
    for name, w in weights.items():
        expected = scores.b @ (p * w) / w.sum()  # from the cached score matrix, not from the runtime's code
        got = np.array(result[name]["scores"])
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-5)
        assert result[name]["labels"] == [1 if s > 0 else -1 for s in got]
        assert result[name]["counts"] == {"vision": n_images * N_RAND, "text": 0}
        np.testing.assert_allclose(result["_set"]["scores"][name], expected, rtol=0, atol=1e-5)
    assert result["_set"]["counts"]["vision"] == n_images * N_RAND  # two recognizers, one encoder pass


def _real_photos() -> list[Path]:
    root = DATASETS / "doordetect-states" / "room_door"
    return sorted((root / "open").glob("*.jpg"))[:3] + sorted((root / "closed").glob("*.jpg"))[:3]


@pytest.fixture(scope="module")
def blocked(tmp_path_factory):
    """One blocked child for both image sets (an interpreter start with torch costs seconds on a shared CPU)."""
    from studio.models import create_scorer

    tmp = tmp_path_factory.mktemp("isolation")
    scorer = create_scorer("tiny:itr", device="cpu")
    paths, weights, prompts = _recognizers(scorer, tmp)
    images = frames()
    np.savez(tmp / "images.npz", images=images)
    sets = {"synthetic": {"images": str(tmp / "images.npz")}}
    sources = {"synthetic": [(f"f{i}", im) for i, im in enumerate(images)]}
    real = _real_photos()
    if len(real) == 6:
        sets["real"] = {"paths": [str(f) for f in real]}
        sources["real"] = [(f.name, f) for f in real]
    result = _run_child({"recognizers": paths, "sets": sets})
    scores = {
        k: compute_scores(scorer, v, prompts, cache=tmp / "cache", n_rand=N_RAND) for k, v in sources.items()
    }
    return result, scores, weights


def test_blocked_runtime_imports_none_of_the_studio_extras(blocked):
    result, _, _ = blocked
    assert result["_modules"] == []


def test_blocked_runtime_matches_cached_matrices_on_synthetic_frames(blocked):
    result, scores, weights = blocked
    _check(result["synthetic"], scores["synthetic"], weights, 6)


def test_blocked_runtime_matches_cached_matrices_on_real_photos(blocked, datasets_dir):
    result, scores, weights = blocked
    assert "real" in result, (
        f"expected 3 open and 3 closed photos under {datasets_dir}/doordetect-states/room_door"
    )
    _check(result["real"], scores["real"], weights, 6)
