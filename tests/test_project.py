import json
import os
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest

from studio import imageio
from studio.project import (
    ProjectError,
    create_project,
    load_project,
    paper_templates,
    resolve_project,
)
from studio.prompts import TemplateError

REPO = Path(__file__).resolve().parents[1]


def _png(seed: int, size: int = 16) -> bytes:
    rng = np.random.default_rng(seed)
    return imageio.encode_png(rng.integers(0, 255, (size, size, 3), dtype=np.uint8))


def _image_folder(root: Path, n_pos: int, n_neg: int, states=("open", "closed")) -> Path:
    for state, n in zip(states, (n_pos, n_neg), strict=True):
        (root / state).mkdir(parents=True)
        for i in range(n):
            (root / state / f"{i:02d}.png").write_bytes(_png(zlib.crc32(f"{state}{i}".encode()) % 1000))
    return root


def test_shipped_projects_are_the_papers_twelve_with_both_template_sets():
    names = sorted(p.name for p in (REPO / "projects").iterdir() if (p / "project.json").exists())
    assert names == sorted(paper_templates())
    for name in names:
        project = load_project(name)
        assert project.images == []
        assert project.prompts("vqa") and project.prompts("itr")


def test_bare_name_resolves_under_projects_and_a_path_stays_a_path(tmp_path):
    assert resolve_project("room") == REPO / "projects" / "room"
    assert resolve_project(tmp_path / "room") == tmp_path / "room"
    assert resolve_project("./room") == Path("./room")


def test_create_with_images_splits_per_state_seeded(tmp_path):
    folder = _image_folder(tmp_path / "src", 14, 12)
    a = create_project(tmp_path / "a", images_from=folder, opt_per_state=10, seed=3, template="room")
    counts = a.counts()
    assert counts["opt"] == {"positive": 10, "negative": 10, "unlabelled": 0}
    assert counts["eval"] == {"positive": 4, "negative": 2, "unlabelled": 0}
    b = create_project(tmp_path / "b", images_from=folder, opt_per_state=10, seed=3)
    c = create_project(tmp_path / "c", images_from=folder, opt_per_state=10, seed=4)
    split = lambda p: sorted((e.file, e.split) for e in p.images)  # noqa: E731
    assert split(a) == split(b)
    assert split(a) != split(c)
    # and it round-trips through disk
    again = load_project(tmp_path / "a")
    assert split(again) == split(a)
    assert [(e.file, e.label) for e in again.images] == [(e.file, e.label) for e in a.images]


def test_real_photos_import(datasets_dir, tmp_path):
    project = create_project(
        tmp_path / "fridge",
        images_from=datasets_dir / "doordetect-states" / "refrigerator",
        template="refrigerator",
    )
    assert project.counts()["opt"] == {"positive": 10, "negative": 10, "unlabelled": 0}
    assert project.counts()["eval"] == {"positive": 30, "negative": 30, "unlabelled": 0}
    assert project.balance_warning() is None
    rgb = imageio.read_image(project.image_path(project.images[0]))
    assert rgb.ndim == 3 and rgb.shape[2] == 3 and rgb.dtype == np.uint8


def test_bad_images_are_reported_by_name_and_left_out_but_keep_their_labels(tmp_path):
    folder = _image_folder(tmp_path / "src", 3, 3)
    (folder / "open" / "broken.png").write_bytes(_png(9)[:40])  # truncated
    (folder / "closed" / "notes.png").write_bytes(b"this is not an image")
    project = create_project(tmp_path / "p", images_from=folder, opt_per_state=2)
    assert len(project.images) == 6
    assert any("broken.png" in line for line in project.import_problems)
    assert any("notes.png" in line for line in project.import_problems)

    # a file that rots on disk after import: reported on load, label kept in labels.json
    victim = project.images[0]
    project.image_path(victim).write_bytes(b"garbage")
    loaded = load_project(tmp_path / "p")
    assert victim.file not in [e.file for e in loaded.images]
    assert [e.file for e, _ in loaded.problems] == [victim.file]
    assert victim.file in loaded.problems[0][1]
    loaded.save()
    labels = json.loads((tmp_path / "p" / "labels.json").read_text())
    assert victim.file in [item["file"] for item in labels["images"]]
    assert len(labels["images"]) == 6


def test_unlisted_images_dropped_into_the_folder_appear_unlabelled(tmp_path):
    project = create_project(tmp_path / "p")
    (project.images_dir / "new.png").write_bytes(_png(1))
    loaded = load_project(tmp_path / "p")
    assert [(e.file, e.label) for e in loaded.images] == [("new.png", None)]


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d.pop("states"), "missing field 'states'"),
        (lambda d: d.update(states={"positive": "open"}), "states.negative"),
        (lambda d: d.update(states={"positive": "open", "negative": "open"}), "must differ"),
        (lambda d: d["templates"].update(vqa="Is it [open, closed]?"), "field 'vqa' must be list"),
        (lambda d: d["templates"].update(itr=[3]), r"itr\[0\] must be a string"),
        (lambda d: d.update(version=7), "version 7 is not supported"),
        (lambda d: d.update(format="something"), "field 'format'"),
        (lambda d: d["settings"].update(n_rand="five"), "settings.n_rand"),
        (lambda d: d["extra_prompts"].update(vqa=[{"text": "x", "polarity": 0}]), r"extra_prompts.vqa\[0\]"),
    ],
)
def test_validation_names_the_field(tmp_path, mutate, message):
    create_project(tmp_path / "p", template="room")
    pfile = tmp_path / "p" / "project.json"
    data = json.loads(pfile.read_text())
    mutate(data)
    pfile.write_text(json.dumps(data))
    with pytest.raises(ProjectError, match=message):
        load_project(tmp_path / "p")


def test_invalid_json_says_where(tmp_path):
    create_project(tmp_path / "p")
    (tmp_path / "p" / "labels.json").write_text('{"images": [}')
    with pytest.raises(ProjectError, match=r"labels.json: not valid JSON \(line 1"):
        load_project(tmp_path / "p")


def test_a_file_that_is_not_utf8_json_says_which(tmp_path):
    create_project(tmp_path / "p")
    (tmp_path / "p" / "labels.json").write_bytes(b"\xff\xfe{}")
    with pytest.raises(ProjectError, match=r"labels.json: not UTF-8 text"):
        load_project(tmp_path / "p")


def test_template_errors_name_the_project_and_the_set(tmp_path):
    project = create_project(tmp_path / "p", template="room")
    project.itr_templates[:] = []
    with pytest.raises(TemplateError, match=r"^project 'p', ITR templates: the prompt list is empty"):
        project.prompts("itr")
    project.vqa_templates[1] = "Is {a, the door [open, closed]"
    with pytest.raises(TemplateError, match=r"^project 'p', VQA templates: template 2: unbalanced braces"):
        project.prompts("vqa")


def test_labels_cannot_point_outside_images(tmp_path):
    create_project(tmp_path / "p")
    (tmp_path / "p" / "labels.json").write_text(json.dumps({"images": [{"file": "../x.png"}]}))
    with pytest.raises(ProjectError, match="plain file name"):
        load_project(tmp_path / "p")


def test_missing_project_file_says_how_to_create_one(tmp_path):
    with pytest.raises(ProjectError, match="studio new"):
        load_project(tmp_path / "nothing")


def test_unbalanced_opt_set_is_warned(tmp_path):
    project = create_project(
        tmp_path / "p", images_from=_image_folder(tmp_path / "s", 4, 2), opt_per_state=10
    )
    assert "unbalanced: 4 open vs 2 closed" in project.balance_warning()


def test_upload_names_cannot_escape_and_refused_files_change_nothing(tmp_path):
    project = create_project(tmp_path / "p")
    entry = project.add_image(_png(1), "../../evil.png", label=1)
    assert entry.file == "evil.png" and (project.images_dir / "evil.png").exists()
    before = sorted(os.listdir(project.images_dir))
    with pytest.raises(imageio.ImageError, match="not.txt"):
        project.add_image(b"hello", "not.txt")
    assert sorted(os.listdir(project.images_dir)) == before
    assert len(project.images) == 1
    same = project.add_image(_png(1), "evil.png")
    assert same is entry  # the same bytes again are the same image
    other = project.add_image(_png(2), "evil.png")
    assert other.file == "evil-1.png"


def test_deleting_the_same_name_twice_keeps_both_in_the_trash(tmp_path):
    project = create_project(tmp_path / "p")
    project.add_image(_png(1), "a.png")
    project.remove_image("a.png")
    project.add_image(_png(2), "a.png")  # a different picture under the freed name
    project.remove_image("a.png")
    trash = tmp_path / "p" / ".trash"
    assert sorted(f.read_bytes() for f in trash.iterdir()) == sorted([_png(1), _png(2)])
    assert (trash / "a.png").read_bytes() == _png(2)  # the latest deletion keeps its own name


def test_delete_is_reversible_until_saved(tmp_path):
    project = create_project(tmp_path / "p", images_from=_image_folder(tmp_path / "s", 2, 2))
    victim = project.images[0].file
    project.remove_image(victim)
    assert (tmp_path / "p" / ".trash" / victim).exists()
    assert victim not in [e.file for e in project.images]
    restored = load_project(
        tmp_path / "p"
    )  # labels.json not yet saved: the image is only missing, label kept
    assert [e.file for e, _ in restored.problems] == [victim]
    project.save(empty_trash=False)
    assert (tmp_path / "p" / ".trash" / victim).exists()
    project.save()
    assert not (tmp_path / "p" / ".trash").exists()
    assert victim not in [e.file for e in load_project(tmp_path / "p").images]


def test_save_is_atomic_under_a_crash(tmp_path):
    """Kill a writer in a loop of saves: the files on disk always parse."""
    project = create_project(tmp_path / "p", template="cabinet")
    script = (
        "import sys; from studio.project import load_project\n"
        f"p = load_project({str(tmp_path / 'p')!r})\n"
        "i = 0\n"
        "while True:\n"
        "    p.extra_itr = [(f'extra {i}', 1)]; p.save(); i += 1\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=REPO)
    try:
        for _ in range(50):
            data = json.loads((tmp_path / "p" / "project.json").read_text())
            assert data["states"] == {"positive": "open", "negative": "closed"}
    finally:
        proc.kill()
        proc.wait()
    (tmp_path / "p" / ".labels.json.x1y2.tmp").write_text(
        "{half"
    )  # what a kill between write and rename leaves
    load_project(tmp_path / "p")  # still loads after the kill, and clears the debris
    assert not list((tmp_path / "p").glob(".*.tmp"))
    assert project.root.exists()


def test_cli_new_and_prompts(tmp_path):
    folder = _image_folder(tmp_path / "src", 3, 3)
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "studio",
            "new",
            str(tmp_path / "p"),
            "--states",
            "open,closed",
            "--images",
            str(folder),
            "--template",
            "cabinet",
            "--opt-per-state",
            "2",
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        check=True,
    ).stdout
    assert "6 images" in out and "opt: 2 open, 2 closed" in out
    lines = subprocess.run(
        [sys.executable, "-m", "studio", "prompts", str(tmp_path / "p"), "--task", "vqa"],
        capture_output=True,
        text=True,
        cwd=REPO,
        check=True,
    ).stdout.splitlines()
    assert len([ln for ln in lines if not ln.startswith("#")]) == 80
    assert lines[0] == "+1\t0\tIs door open?"
    assert lines[1] == "-1\t0\tIs door closed?"
    bad = subprocess.run(
        [sys.executable, "-m", "studio", "new", str(tmp_path / "q"), "--states", "open"],
        capture_output=True,
        text=True,
        cwd=REPO,
    )
    assert bad.returncode == 2 and "two names" in bad.stderr


def test_bad_files_in_an_import_do_not_leave_d_opt_short(tmp_path):
    folder = _image_folder(tmp_path / "src", 14, 12)
    for i in range(10):  # more bad files than D_opt holds: whatever the draw, some would have landed in it
        (folder / "open" / f"{i:02d}.png").write_bytes(b"not an image")
    project = create_project(tmp_path / "p", images_from=folder, opt_per_state=3, seed=0)
    assert len(project.import_problems) == 10
    assert project.counts()["opt"] == {"positive": 3, "negative": 3, "unlabelled": 0}
    assert project.counts()["eval"] == {"positive": 1, "negative": 9, "unlabelled": 0}
    assert project.balance_warning() is None


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"opt_per_state": -1}, "opt_per_state must be a non-negative integer"),
        ({"seed": -2}, "seed must be a non-negative integer"),
        ({"positive": "open", "negative": "shut"}, "no sub-folder 'shut'"),
        ({"images_from": "missing"}, "no such folder"),
    ],
)
def test_refused_new_project_leaves_nothing_behind(tmp_path, kwargs, message):
    folder = _image_folder(tmp_path / "src", 3, 3)
    kwargs = {"images_from": folder, **kwargs}
    if kwargs["images_from"] == "missing":
        kwargs["images_from"] = tmp_path / "missing"
    with pytest.raises(ProjectError, match=message):
        create_project(tmp_path / "p", **kwargs)
    assert not (tmp_path / "p").exists()  # no half-imported images/ without a project file


def test_a_very_long_upload_name_is_shortened_not_refused(tmp_path):
    project = create_project(tmp_path / "p")
    long_name = "x" * 300 + ".png"
    entry = project.add_image(_png(3), long_name)
    assert len(entry.file.encode()) <= 120 and entry.file.endswith(".png")
    assert project.image_path(entry).is_file()
    other = project.add_image(_png(4), "x" * 299 + "y.png")  # same start, other name: another file
    assert other.file != entry.file
