"""`studio clips …`: continuous projects (how far along a change is), from clips to a recognizer.

    studio clips new DIR --states closed,open [--template T] [--model M]
    studio clips add PROJECT SOURCE [--name N] [--split opt|eval] [--fps F] [--topic T] [--start S] [--end E]
                     [--halfway H]
    studio clips sim PROJECT [--change door|light] [--n 6] [--eval 2] [--seed 0]   (rendered, labelled clips)
    studio clips tune PROJECT [--engine fast|deap] [--generations G] [--population P] [--seed S]
    studio clips eval PROJECT          (OPT / ONE / ALL: fit error and halfway error on opt and eval clips)
    studio clips export PROJECT -o FILE.json [--setting opt|one|all]

Frames come through studio.runtime.sources (videos, folders, robot logs), N per clip evenly in time, scored
through the score cache. `studio watch` runs the exported file (studio.cli.clips_watch).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "clips",
        help="Continuous projects: clips of a change → tune → eval → export a progress recognizer.",
        description="Continuous states (Kawaharazuka et al., RA-L 2024): progress of a change, tuned on clips.",
    )
    cs = p.add_subparsers(dest="clips_command", metavar="ACTION", required=True)

    new = cs.add_parser("new", help="create a continuous project")
    new.add_argument("folder")
    new.add_argument(
        "--states", required=True, metavar="START,END", help="the start and end state, e.g. closed,open"
    )
    new.add_argument("--template", action="append", help="an ITR template, '[END, START]' slot (repeatable)")
    new.add_argument("--model", help="model spec (default: the studio's default ITR model)")
    new.set_defaults(func=run_new)

    add = cs.add_parser("add", help="add a clip (video, folder of frames or robot log)")
    add.add_argument("project")
    add.add_argument("source")
    add.add_argument("--name")
    add.add_argument("--split", choices=("opt", "eval"), default="opt")
    add.add_argument(
        "--fps", type=float, help="a folder of frames: frames per second (default the project's)"
    )
    add.add_argument("--topic", help="a robot log's image topic")
    add.add_argument("--start", type=float, help="trim: seconds where the change starts")
    add.add_argument("--end", type=float, help="trim: seconds where it ends")
    add.add_argument("--halfway", type=float, help="the labelled halfway time (seconds), for eval")
    add.set_defaults(func=run_add)

    sim = cs.add_parser("sim", help="render labelled clips of a change in the simulator and add them")
    sim.add_argument("project")
    sim.add_argument("--change", choices=("door", "light"), default="door")
    sim.add_argument("--n", type=int, default=6, help="clips for tuning (split opt)")
    sim.add_argument("--eval", type=int, default=2, help="clips held out (split eval)")
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--fps", type=float, default=6.0)
    sim.set_defaults(func=run_sim)

    tune = cs.add_parser("tune", help="score the clips' frames and run the GA (OPT), ONE and ALL")
    tune.add_argument("project")
    tune.add_argument("--model")
    tune.add_argument("--engine", choices=("fast", "deap"), default="fast")
    tune.add_argument("--generations", type=int, default=1000)
    tune.add_argument("--population", type=int, default=300)
    tune.add_argument("--seed", type=int)
    tune.add_argument("--cache", help="score cache folder (default the studio's)")
    tune.add_argument("--device")
    tune.set_defaults(func=run_tune)

    ev = cs.add_parser("eval", help="print OPT / ONE / ALL on the opt and eval clips of the latest run")
    ev.add_argument("project")
    ev.add_argument("--model")
    ev.add_argument("--json", action="store_true")
    ev.add_argument(
        "--plot", metavar="FILE.html", help="write each clip's curve and fitted sigmoid as one HTML page"
    )
    ev.set_defaults(func=run_eval)

    ex = cs.add_parser("export", help="write the continuous recognizer JSON")
    ex.add_argument("project")
    ex.add_argument("-o", "--output", required=True)
    ex.add_argument("--setting", choices=("opt", "one", "all"), default="opt")
    ex.add_argument("--model")
    ex.add_argument("--device")
    ex.set_defaults(func=run_export)


def run_new(args: argparse.Namespace) -> int:
    from studio.project.clips import create_clips_project
    from studio.project.format import DEFAULT_MODEL

    states = [s.strip() for s in args.states.split(",")]
    if len(states) != 2:
        raise ValueError(f"--states takes START,END (two names), not {args.states!r}")
    project = create_clips_project(
        args.folder,
        start=states[0],
        end=states[1],
        templates=args.template,
        model=args.model or DEFAULT_MODEL,
    )
    print(
        f"created continuous project {project.root} ({states[0]} → {states[1]}, {len(project.prompts())} prompts)"
    )
    return 0


def run_add(args: argparse.Namespace) -> int:
    from studio.project.clips import ClipEntry, load_clips_project

    project = load_clips_project(args.project)
    source = Path(args.source)
    entry = ClipEntry(
        name=args.name or source.stem,
        source=str(source.resolve()),
        split=args.split,
        fps=args.fps,
        topic=args.topic,
        start=args.start,
        end=args.end,
        halfway=args.halfway,
    )
    project.add_clip(entry)
    project.save()
    print(f"added clip {entry.name} ({entry.split}) to {project.root}")
    return 0


def run_sim(args: argparse.Namespace) -> int:
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from studio.project.clips import ClipEntry, load_clips_project
    from studio.sim.clips import clip_specs, render_clips

    project = load_clips_project(args.project)
    specs = clip_specs(args.n + args.eval, args.change, seed=args.seed, fps=args.fps)
    entries = render_clips(project.root / "clips", specs)
    for i, e in enumerate(entries):
        project.add_clip(
            ClipEntry(
                name=e["name"],
                source=str(Path(e["folder"]).relative_to(project.root)),
                split="opt" if i < args.n else "eval",
                fps=e["fps"],
                halfway=e["halfway"],
            )
        )
    project.save()
    print(
        f"rendered {len(entries)} {args.change} clips into {project.root / 'clips'} ({args.n} opt, {args.eval} eval)"
    )
    return 0


def run_tune(args: argparse.Namespace) -> int:
    from studio.models import create_scorer
    from studio.project.clips import load_clips_project
    from studio.tuning import clips as tc
    from studio.tuning.ga_types import GASettings

    project = load_clips_project(args.project)
    if not project.clips:
        raise ValueError(f"{project.root}: no clips yet (`studio clips add` or `studio clips sim`)")
    model = args.model or project.model
    scorer = create_scorer(model, device=args.device)
    prompts = project.prompts()
    sampled = []
    for entry in project.clips:
        from studio.app.clips_work import sample_clip  # one sampler for the CLI and the app

        times, frames = sample_clip(project, entry)
        sampled.append((entry.name, times, frames, entry.halfway))
    s = project.settings
    clips, _ = tc.score_clips(
        scorer,
        sampled,
        prompts,
        cache=args.cache,
        n_rand=int(s["n_rand"]),
        max_shift=float(s["max_shift"]),
        order=str(s["augment_order"]),
    )
    import numpy as np

    seed = int(s.get("seed", 0)) if args.seed is None else args.seed
    settings = GASettings(population=args.population, generations=args.generations)
    run = tc.tune(
        clips,
        [e.split for e in project.clips],
        np.array([p.polarity for p in prompts], dtype=np.float64),
        engine=args.engine,
        settings=settings,
        seed=seed,
        prompts=prompts,
    )
    run.update({"model": model, "weights_sha256": scorer.weights_sha256, "n_frames": project.n_frames})
    path = tc.save_run(tc.run_path(project.root, model), run)
    if getattr(scorer, "random_weights", False):
        print(f"NOTE: {model} has random weights: the fit errors below mean nothing.", file=sys.stderr)
    print(
        f"tuned {run['n_opt']} clips ({run['n_eval']} held out), {len(prompts)} prompts; run saved to {path}"
    )
    print(_table(run))
    return 0


def _table(run: dict[str, Any]) -> str:
    lines = ["setting  fit(opt)  fit(eval)  halfway err eval (s)"]
    for name in ("opt", "one", "all"):
        fit = run["settings"][name]["fit"]
        ev = fit.get("eval", {})
        half = ev.get("halfway_error_s")
        lines.append(
            f"{name.upper():<8} {fit['opt']['fit_error']:<9.4f} "
            f"{'-' if not ev else format(ev['fit_error'], '.4f'):<10} {'-' if half is None else format(half, '.3f')}"
        )
    return "\n".join(lines)


def run_eval(args: argparse.Namespace) -> int:
    from studio.project.clips import load_clips_project
    from studio.tuning import clips as tc

    project = load_clips_project(args.project)
    run = tc.load_run(tc.run_path(project.root, args.model or project.model))
    if args.json:
        print(
            json.dumps(
                {
                    k: {"fit": v["fit"], "eval_clips": v.get("eval_clips", [])}
                    for k, v in run["settings"].items()
                }
            )
        )
    else:
        print(_table(run))
    if args.plot:
        from studio.tuning.clips_plot import write

        print(f"wrote {write(args.plot, run, f'{project.name}: clips and fitted sigmoids')}", file=sys.stderr)
    return 0


def run_export(args: argparse.Namespace) -> int:
    from studio.models import create_scorer
    from studio.project.clips import load_clips_project
    from studio.recognizer.io import save
    from studio.tuning import clips as tc

    project = load_clips_project(args.project)
    model = args.model or project.model
    path = tc.run_path(project.root, model)
    run = tc.load_run(path) if path.exists() or args.setting != "all" else None
    scorer = create_scorer(model, device=getattr(args, "device", None))
    doc = tc.export(project, scorer, args.setting, run)
    written = save(doc, args.output)
    print(tc.describe(doc, written))
    return 0
