"""The five first steps of a project, shown under the header until they are all done (issue 31: "no first steps on
the first screen"): add images → label → score → tune → export, the next one highlighted with where to do it.

Worked out from what is on disk and in the app (no viser here), so tested without a browser.
"""

from __future__ import annotations

from studio.app.state import AppState

#: (step, where and how) in order.
STEPS = (
    ("Add images", "Images tab: choose files, or drop them on the page"),
    ("Label", "Label tab: 1 / 2 for each state, ← → to move"),
    ("Score", "Scores tab: Score (the model reads each image once)"),
    ("Tune", "Tuning tab: Run the GA"),
    ("Export", "Export tab: Export and download"),
)
NEXT_CSS = "background:#fff3bf;padding:1px 6px;border-radius:4px"
#: the tabs whose work needs images: hidden on a project with none, so a new user's first screen offers only what can
#: be done first (the project, adding images, the prompts and model to look at, the templates-alone export, the robot)
NEEDS_IMAGES = ("Label", "Scores", "Tuning", "Results")


def done_steps(state: AppState) -> list[bool]:
    """Which of STEPS are done for the open project."""
    from studio.app.actions import work_model
    from studio.tuning.runs import list_runs

    p = state.project
    if p is None:
        return [False] * len(STEPS)
    labels = {e.label for e in p.images if e.label is not None}
    try:
        tuned = bool(list_runs(p, work_model(state)))
    except (OSError, ValueError):
        tuned = False
    job = state.jobs.get("scores")
    scored = tuned or (job is not None and job.status.state == "done")
    exports = p.root / "exports"
    exported = exports.is_dir() and any(exports.glob("*.json"))
    return [bool(p.images), labels >= {1, -1}, scored, tuned, exported]


def hidden_tabs(state: AppState) -> list[str]:
    """The tabs not needed yet: those of NEEDS_IMAGES while the open project has no image; none otherwise (a tab
    that is shown stays shown: hiding Tuning from someone mid-way would lose their place)."""
    p = state.project
    if p is None or p.images:
        return []
    return list(NEEDS_IMAGES)


def hidden_tabs_marker(state: AppState) -> str:
    """The HTML the page's shim reads to hide tabs (studio.app.viser_page: `[data-studio-hide-tabs]`)."""
    names = hidden_tabs(state)
    return f'<span data-studio-hide-tabs="{",".join(names)}"></span>' if names else ""


def first_steps(state: AppState) -> str:
    """The steps as one line of markdown, the next one highlighted with its how; "" once every step is done."""
    done = done_steps(state)
    if all(done):
        return ""
    nxt = done.index(False)
    parts = []
    for i, ((name, how), ok) in enumerate(zip(STEPS, done, strict=True)):
        if ok:
            parts.append(f"✓ {i + 1}. {name}")
        elif i == nxt:
            parts.append(f'<span style="{NEXT_CSS}">**→ {i + 1}. {name}** — {how}</span>')
        else:
            parts.append(f"{i + 1}. {name}")
    return "**First steps** · " + " · ".join(parts)
