"""Issue 23 §5: `studio watch --collect PROJECT` keeps every frame it collected when the app edits the project
meanwhile. Real tracker, real Collector, real project folder and the app's own actions; the predictions are
planted (as in test_sources) so which frames are unsure is known."""

from __future__ import annotations

import numpy as np

from studio import imageio
from studio.app import actions, upload_actions
from studio.app.state import AppState
from studio.project import ProjectChangedError, create_project, load_project
from studio.runtime import Prediction


def _app_edit(state: AppState, fn, *args) -> None:
    """An edit as the app makes it: refused when the watch saved since, the app reloads and the user redoes it."""
    try:
        fn(state, *args)
    except ProjectChangedError:
        actions.open_project(state, state.project.root, "reloaded")
        fn(state, *args)


def test_frames_collected_while_the_app_labels_deletes_and_uploads_are_all_kept(tmp_path):
    from studio.cli.watch_cmd import Collector
    from studio.runtime.tracker import StateTracker, TrackedSet

    project = create_project(tmp_path / "proj", positive="open", negative="closed")
    for i in range(3):
        png = imageio.encode_png(np.full((8, 8, 3), 200 + i, np.uint8))
        project.add_image(png, f"photo{i}.png", None, "opt")
    project.save()
    app = AppState()
    actions.open_project(app, project.root)  # the app has the project open before the watch starts

    tracked = TrackedSet.of_trackers({"door": StateTracker(("open", "closed"), name="door")})
    collector = Collector(str(project.root), "cam", context=0)
    actions.set_label(app, "photo0.png", 1)  # the app saves after the watch opened the project
    unsure = [2, 5, 8, 11]
    edits = {
        4: (actions.set_label, "photo1.png", -1),
        7: (actions.delete_image, "photo2.png"),
        10: (upload_actions.upload, "new.png", imageio.encode_png(np.full((8, 8, 3), 9, np.uint8))),
    }
    for i in range(13):
        pred = Prediction("x", -1, 0.0, 0.0, p=0.45 if i in unsure else 0.1, unsure=i in unsure)
        collector.step(tracked.feed(i / 10, {"door": pred}), np.full((4, 4, 3), i, np.uint8), tracked)
        if i in edits:
            fn, *args = edits[i]
            _app_edit(app, fn, *args)
    collector.close()

    frames = [f"cam-t{i / 10:.3f}s-f{i:06d}.png" for i in unsure]
    assert collector.added == frames
    final = {e.file: e.label for e in load_project(project.root).images}
    assert final == {"photo0.png": 1, "photo1.png": -1, "new.png": None, **dict.fromkeys(frames)}
    for i, name in zip(unsure, frames, strict=True):
        assert np.array_equal(
            imageio.read_image(project.root / "images" / name), np.full((4, 4, 3), i, np.uint8)
        )
