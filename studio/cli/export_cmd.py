"""`studio export` (a tuned project → recognizer JSON) and `studio predict` (recognizer JSON + images → states).

Thin on purpose: the logic lives in studio.recognizer and studio.runtime.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="Write a recognizer JSON from a project's latest tuning run.",
        description=(
            "Write the recognizer JSON a robot loads (studio.runtime) from the latest tuning run of the chosen model. "
            "The paper's robot used the ALL setting; OPT (the GA's weights) is the default here."
        ),
    )
    p.add_argument("project", help="project folder, or a name under projects/")
    p.add_argument("-o", "--output", required=True, help="the recognizer file to write, e.g. door.json")
    p.add_argument("--model", help="model spec (default: the project's model); its latest run is exported")
    p.add_argument(
        "--setting", choices=("opt", "one", "all"), default="opt", help="which weights (default opt)"
    )
    p.add_argument(
        "--prune-below",
        type=float,
        default=None,
        help="VQA: leave out questions weighted below this when that changes nothing on D_opt (default 0.1; 0: keep all)",
    )
    p.add_argument(
        "--onnx",
        action="store_true",
        help="also write the ITR image tower as ONNX beside the JSON (OUTPUT with .onnx), so a robot predicts with "
        "onnxruntime and no torch; needs a resize-first augmentation order (resize-then-shift, or "
        "reduce-resize-then-shift: new projects')",
    )
    p.add_argument(
        "--int8",
        action="store_true",
        help="with --onnx: quantize the tower to int8 (onnxruntime.quantization), measured against fp32 on the "
        "project's labelled images (largest |Δp|, verdict agreement: written into the model card) and refused "
        "below --int8-min-agreement",
    )
    p.add_argument(
        "--int8-method",
        choices=("dynamic", "static"),
        default="dynamic",
        help="int8 weights only "
        "(dynamic, default) or weights and activations calibrated on the project's images (static)",
    )
    p.add_argument(
        "--int8-min-agreement",
        type=float,
        default=None,
        metavar="SHARE",
        help="the lowest verdict agreement with fp32 that ships (default 0.98)",
    )
    p.add_argument("--device", help="torch device for the model (default: the GPU if there is one)")
    p.set_defaults(func=run_export)

    q = sub.add_parser(
        "predict",
        help="Predict the state of images with a recognizer JSON, one line per image.",
        description="Predict with a recognizer JSON: one line per image (state, ±1, score, margin to the threshold).",
    )
    q.add_argument("recognizer", help="a recognizer JSON written by `studio export`")
    q.add_argument("images", nargs="+", metavar="IMAGE", help="image files")
    q.add_argument("--json", action="store_true", help="one JSON object per line instead of text")
    q.add_argument(
        "--allow-weights-mismatch",
        action="store_true",
        help="predict even when the model's weights differ from those the recognizer was tuned with",
    )
    q.add_argument("--device", help="torch device for the model (default: the GPU if there is one)")
    add_backend_args(q, default_threads=0)
    q.set_defaults(func=run_predict)


def add_backend_args(p: argparse.ArgumentParser, default_threads: int) -> None:
    """--backend and --threads, the same on predict, watch, ros1 and ros2 (studio.runtime.node_options)."""
    p.add_argument(
        "--backend",
        choices=("auto", "torch", "onnx"),
        default="auto",
        help="run the model through torch or the recognizer's ONNX tower (default auto: torch where installed)",
    )
    p.add_argument(
        "--threads",
        type=_threads,
        default=default_threads,
        metavar="N",
        help="intra-op threads for the model (torch, onnxruntime with spinning off, OpenCV); 0: the libraries' "
        f"defaults, one spinning thread per core (default {default_threads})",
    )
    p.add_argument(
        "--trust-onnx",
        action="store_true",
        help="run an ONNX tower that uses operators outside those `studio export --onnx` writes (loops, "
        "data-sized outputs: no cost bound); only for a tower from a source you trust",
    )


def _threads(text: str) -> int:
    """--threads as a whole number in range (argparse's own error names the flag otherwise)."""
    from studio.runtime.node_options import NodeOptionError, check_threads

    try:
        return check_threads(int(text), "N")
    except (ValueError, NodeOptionError) as err:
        raise argparse.ArgumentTypeError(
            str(err) if isinstance(err, NodeOptionError) else f"N must be a whole number, not {text!r}"
        ) from None


def backend_arg(args: argparse.Namespace) -> str | None:
    return None if args.backend == "auto" else args.backend


def run_export(args: argparse.Namespace) -> int:
    from studio import recognizer as rec
    from studio.project import load_project
    from studio.project.clips import is_continuous_project
    from studio.tuning import freeze
    from studio.tuning.export import export_project

    if is_continuous_project(args.project):  # a continuous project: `studio clips export` does it
        from studio.cli.clips_cmd import run_export as run_clips_export

        return run_clips_export(args)
    if args.int8 and not args.onnx:
        raise ValueError("--int8 quantizes the ONNX image tower: give --onnx too")
    if args.int8_min_agreement is not None and not 0 <= args.int8_min_agreement <= 1:
        raise ValueError(f"--int8-min-agreement is a share in [0, 1], not {args.int8_min_agreement}")
    project = load_project(args.project)
    kwargs = {} if args.prune_below is None else {"prune_below": args.prune_below}
    scorer = None
    if args.onnx:
        from studio.models import create_scorer

        scorer = create_scorer(args.model or project.model, device=args.device)
        kwargs["scorer"] = scorer
    doc = export_project(project, model_spec=args.model, setting=args.setting, device=args.device, **kwargs)
    if args.onnx:
        from studio.models.onnx_export import ExportWriteError
        from studio.tuning.onnx_checks import attach_beside

        try:
            doc = attach_beside(doc, scorer, args.output)
        except (
            ExportWriteError
        ) as err:  # keep what was made: the recognizer, without the tower it could not write
            kept = _save(rec, doc, args.output)
            raise ExportWriteError(
                f"{err}. The recognizer itself was saved to {kept}, without its ONNX tower"
            ) from None
        if args.int8:
            from studio.cli.int8_export import MIN_AGREEMENT, Int8Refused, attach_int8

            floor = MIN_AGREEMENT if args.int8_min_agreement is None else args.int8_min_agreement
            try:
                doc = attach_int8(doc, args.output, project, method=args.int8_method, min_agreement=floor)
            except Int8Refused as err:  # the fp32 recognizer is still good: saved, and the refusal said
                kept = _save(rec, doc, args.output)
                print(f"studio: error: {err}. Saved {kept} with the fp32 tower.", file=sys.stderr)
                return 1
    path = _save(rec, doc, args.output)
    print(freeze.summary(doc, path))
    if "onnx" in doc:
        print(
            f"  image tower for onnxruntime: {path.with_name(doc['onnx']['file'])} (sha256 {doc['onnx']['sha256'][:12]}…)"
        )
    if "int8" in doc["model_card"]:
        q = doc["model_card"]["int8"]
        delta = ", ".join(f"{k} {v:.4f}" for k, v in q.items() if k.startswith("max_abs"))
        print(
            f"  int8 ({q['method']}): verdicts agree with fp32 on {q['agreement']:.1%} of {q['images']} labelled "
            f"images, {delta} (ships at ≥ {q['min_agreement']:.0%})"
        )
    return 0


def _save(rec, doc: dict, output: str) -> Path:
    """rec.save, a full disk said as an error naming the file (the write is atomic: nothing partial is left)."""
    try:
        return rec.save(doc, output)
    except OSError as err:
        raise ValueError(
            f"{output}: the recognizer could not be written ({err.strerror or err}; disk full?); nothing partial "
            "was left there"
        ) from None


def run_predict(args: argparse.Namespace) -> int:
    import warnings

    from studio.cli.progress import printable
    from studio.imageio import ImageError, read_image
    from studio.runtime import RandomWeightsWarning, Recognizer
    from studio.tuning import freeze

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RandomWeightsWarning)  # said below, once, in the CLI's own words
        recognizer = Recognizer.load(
            args.recognizer,
            device=args.device,
            allow_weights_mismatch=args.allow_weights_mismatch,
            backend=backend_arg(args),
            threads=args.threads or None,
            trust_onnx=args.trust_onnx,
        )
    card = recognizer.doc["model_card"]
    if card.get("random_weights"):
        # stderr: the lines on stdout stay one per image, for scripts. Not the card's note: written at export, it
        # speaks of accuracies that predict does not print.
        print(
            f"NOTE: {printable(recognizer.doc['model']['spec'])} has random weights: the verdicts below mean nothing, "
            "and this recognizer must not be used on a robot.",
            file=sys.stderr,
        )
    # the card's own words, less the random-weights sentence just said; escaped, as a file may come from anyone
    note = str(card.get("note") or "").replace(
        freeze.random_weights_note(recognizer.doc["model"]["spec"]), ""
    )
    note = note.replace(freeze.TINY_NOTE, "").strip()
    if note:
        print(f"note: {printable(note)}", file=sys.stderr)
    failed = 0
    for name in args.images:
        try:
            image = read_image(name)
        except ImageError as err:
            print(f"studio: error: {printable(str(err))}", file=sys.stderr)
            failed += 1
            continue
        p = recognizer.predict(image)
        if getattr(recognizer, "form", "discrete") == "continuous":  # progress, not a verdict (studio clips)
            row = {"image": name, **p.to_json()}
            print(
                json.dumps(row)
                if args.json
                else f"{printable(name)}\tprogress={p.progress:.3f}\t{printable(p.state)}"
            )
            sys.stdout.flush()
            continue
        if (
            args.json
        ):  # json.dumps escapes an undecodable byte of a file name as \udcNN: it never stops the loop
            row = {"image": name, "state": p.state, "label": p.label, "score": p.score, "margin": p.margin}
            # probs: state name → p for every recognizer (binary too; null without a calibration); verdict says
            # what an unsure verdict is between ("unsure: yellow or red")
            print(json.dumps({**row, "p": p.p, "unsure": p.unsure, "probs": p.probs, "verdict": p.verdict}))
        else:
            prob = "p=-" if p.p is None else f"p={p.p:.3f}"  # "-": the recognizer carries no calibration
            probs = (
                ""
                if p.probs is None or len(p.probs) == 2
                else "\t" + " ".join(f"{printable(k)}={v:.3f}" for k, v in p.probs.items())
            )
            print(
                f"{printable(name)}\t{printable(p.verdict if recognizer.n_states > 2 else p.state)}\t{p.label:+d}\tscore={p.score:.6f}\tmargin={p.margin:+.6f}"
                f"\t{prob}\tunsure={'yes' if p.unsure else 'no'}{probs}"
            )
        sys.stdout.flush()
    return 2 if failed else 0
