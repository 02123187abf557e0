"""The app's logic without a browser: safe zip import, the edit actions on disk, a real viser server's handles,
and kills at random moments during edits."""

from __future__ import annotations

import contextlib
import io
import json
import random
import signal
import stat
import struct
import subprocess
import sys
import time
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest

from studio.app import actions, upload_actions
from studio.app.state import AppState
from studio.imageio import encode_png
from studio.project import MAX_NAME_BYTES, create_project, load_project, zipimport
from tests.workers import free_port

REPO = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def studio_app(root: Path):
    """The studio app on a real viser server on a free localhost port, stopped afterwards."""
    import viser

    from studio.app.server import build_app

    port = free_port()  # this xdist worker's own (tests/workers.py)
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    try:
        yield build_app(server, root, robot=False)
    finally:
        server.stop()


def png(seed: int, size: tuple[int, int] = (24, 32)) -> bytes:
    rng = np.random.default_rng(seed)
    return encode_png(rng.integers(0, 255, (*size, 3), dtype=np.uint8))


def bomb_png(width: int = 100_000, height: int = 100_000) -> bytes:
    """A PNG header claiming 10 gigapixels, in a few dozen bytes."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    return b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + chunk + struct.pack(">I", zlib.crc32(chunk))


def make_zip(members: dict[str, bytes], *, links: tuple[str, ...] = ()) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
        for name in links:
            info = zipfile.ZipInfo(name)
            info.create_system = 3
            info.external_attr = (stat.S_IFLNK | 0o777) << 16
            zf.writestr(info, "/etc/passwd")
    return buf.getvalue()


@pytest.fixture
def state(tmp_path: Path) -> AppState:
    project = create_project(
        tmp_path / "p", positive="open", negative="closed", template="room", model="tiny:itr"
    )
    s = AppState()
    actions.open_project(s, project.root)
    return s


def disk(root: Path) -> tuple[bytes, bytes, list[str]]:
    return (
        (root / "labels.json").read_bytes(),
        (root / "project.json").read_bytes(),
        sorted(p.name for p in (root / "images").iterdir()),
    )


# --- zip import ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "evil, why",
    [
        ("../escape.png", "'..'"),
        ("photos/../../escape.png", "'..'"),
        ("/etc/escape.png", "absolute path"),
        ("C:/escape.png", "absolute path"),
        ("..\\escape.png", "'..'"),
    ],
)
def test_zip_names_that_escape_refuse_the_whole_archive(evil: str, why: str) -> None:
    data = make_zip({"good.png": png(1), evil: png(2)})
    with pytest.raises(zipimport.ZipImportError, match=why) as err:
        zipimport.read_zip(data, "evil.zip")
    assert "evil.zip" in str(err.value) and evil in str(err.value)


def test_zip_links_and_junk() -> None:
    with pytest.raises(zipimport.ZipImportError, match="symbolic link"):
        zipimport.read_zip(make_zip({"a.png": png(1)}, links=("b.png",)), "links.zip")
    with pytest.raises(zipimport.ZipImportError, match="not a readable zip"):
        zipimport.read_zip(b"PK\x03\x04 this is no archive", "broken.zip")


def test_zip_members_validated_labels_from_folders() -> None:
    data = make_zip(
        {
            "set/open/a.png": png(1),
            "set/closed/b.png": png(2),
            "set/eval/Closed/c.png": png(3),
            "set/d.png": png(4),
            "set/bomb.png": bomb_png(),
            "set/corrupt.png": png(5)[:50],
            "set/notes.txt": b"hello",
            "__MACOSX/set/._a.png": b"\x00\x05\x16\x07",
            "set/.DS_Store": b"\x00",
        }
    )
    out = zipimport.read_zip(data, "set.zip", positive="open", negative="closed")
    got = {z.file_name: (z.label, z.split) for z in out.images}
    assert got == {
        "set_open_a.png": (1, None),
        "set_closed_b.png": (-1, None),
        "set_eval_Closed_c.png": (-1, "eval"),
        "set_d.png": (None, None),
    }
    left = "\n".join(out.left_out)
    assert "set/bomb.png" in left and "decompression bomb" in left
    assert "set/corrupt.png" in left and "not a readable image" in left
    assert "set/notes.txt: not an image file" in left
    assert "DS_Store" not in left and "MACOSX" not in left


def test_zip_member_larger_than_the_cap_is_left_out(monkeypatch: pytest.MonkeyPatch) -> None:
    from studio import imageio

    monkeypatch.setattr(imageio, "MAX_FILE_BYTES", 2000)
    big = encode_png(np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8))
    assert len(big) > 2000
    out = zipimport.read_zip(make_zip({"big.png": big, "small.png": png(1, (4, 4))}), "z.zip")
    assert [z.member for z in out.images] == ["small.png"]
    assert "big.png" in out.left_out[0] and "limit" in out.left_out[0]


# --- actions ------------------------------------------------------------------------------------------------------


def test_upload_image_zip_duplicates_and_refusals(state: AppState) -> None:
    root = state.project.root
    report = upload_actions.upload(state, "door.png", png(1))
    assert report.added == ["door.png"] and not report.error
    assert json.loads((root / "labels.json").read_text())["images"] == [
        {"file": "door.png", "label": None, "split": "opt"}
    ]

    before = disk(root)
    for name, data, why in [
        ("again.png", png(1), "same picture is already in the project as door.png"),
        ("broken.png", png(2)[:40], "broken.png: not a readable image"),
        ("notes.txt", b"just words", "notes.txt: not a readable image"),
        ("bomb.png", bomb_png(), "decompression bomb"),
        ("evil.zip", make_zip({"ok.png": png(3), "../x.png": png(4)}), "'..'"),
        ("empty.zip", make_zip({}), "holds no images"),
    ]:
        report = upload_actions.upload(state, name, data)
        assert not report.added
        assert why in (report.error or ""), (name, report)
        assert disk(root) == before, f"refusing {name} changed the project"

    report = upload_actions.upload(
        state, "photos.zip", make_zip({"open/a.png": png(5), "closed/b.png": png(6)})
    )
    assert report.added == ["open_a.png", "closed_b.png"]
    assert load_project(root).find("closed_b.png").label == -1


def test_long_names_are_shortened_so_every_image_lands_and_is_saved(state: AppState) -> None:
    """A zip's folders are joined into one file name, which can pass the file system's 255 bytes: such a member
    once raised mid-archive, after the members before it were written but before labels.json was saved."""
    root = state.project.root
    deep = "open/" + "a" * 200 + "/" + "é" * 100 + ".png"
    members = {
        "open/first.png": png(7),
        deep: png(8),
        "open/" + "a" * 200 + "/" + "é" * 100 + "x.png": png(9),
    }
    report = upload_actions.upload(state, "deep.zip", make_zip(members))
    assert not report.error and not report.refused, report
    assert len(report.added) == 3 and len(set(report.added)) == 3
    assert all(len(f.encode()) <= MAX_NAME_BYTES + 4 and f.endswith(".png") for f in report.added)
    saved = {e["file"]: e["label"] for e in json.loads((root / "labels.json").read_text())["images"]}
    assert saved == dict.fromkeys(report.added, "positive")
    long_single = "b" * 250 + ".png"  # a browser sends the file's own name, whatever its length
    report = upload_actions.upload(state, long_single, png(10))
    assert len(report.added) == 1 and (root / "images" / report.added[0]).is_file()


def test_a_write_that_fails_mid_archive_leaves_that_member_out_and_saves_the_rest(
    state: AppState, monkeypatch: pytest.MonkeyPatch
) -> None:
    project = state.project
    real_add = project.add_image

    def add_image(data, name, *args, **kw):  # the disk fills up at the second member
        if name == "open_b.png":
            raise OSError(28, "No space left on device")
        return real_add(data, name, *args, **kw)

    monkeypatch.setattr(project, "add_image", add_image)
    report = upload_actions.upload(state, "z.zip", make_zip({"open/a.png": png(11), "open/b.png": png(12)}))
    assert report.added == ["open_a.png"] and not report.error
    assert report.refused == ["open/b.png: could not be written into images/ (No space left on device)"]
    saved = json.loads((project.root / "labels.json").read_text())["images"]
    assert saved == [{"file": "open_a.png", "label": "positive", "split": "opt"}]


def test_label_split_delete_restore_and_trash(state: AppState) -> None:
    root = state.project.root
    for i in range(3):
        upload_actions.upload(state, f"i{i}.png", png(10 + i))
    actions.set_label(state, "i0.png", 1)
    actions.set_split(state, "i1.png", "eval")
    assert load_project(root).find("i0.png").label == 1
    assert load_project(root).find("i1.png").split == "eval"

    actions.delete_image(state, "i1.png")
    assert (root / ".trash" / "i1.png").is_file()
    assert [e.file for e in load_project(root).images] == ["i0.png", "i2.png"]
    assert actions.restore_last(state) == "i1.png"
    assert load_project(root).find("i1.png").split == "eval", "restoring keeps the label and split it had"
    assert actions.restore_last(state) is None

    actions.delete_image(state, "i2.png")
    assert actions.empty_trash(state) == 1
    assert not (root / ".trash").exists()
    assert actions.restore_last(state) is None


def test_templates_saved_only_when_they_expand(state: AppState) -> None:
    root = state.project.root
    prompts, draft = actions.edit_templates(state, "vqa", "Is the {big, } door [open, closed]?")
    assert prompts is not None and len(prompts) == 4 and draft.saved
    saved = json.loads((root / "project.json").read_text())["templates"]["vqa"]
    assert saved == ["Is the {big, } door [open, closed]?"]

    prompts, draft = actions.edit_templates(
        state, "vqa", "Is the {big, } door [open, closed]?\nIs it [open]?"
    )
    assert prompts is None and not draft.saved
    assert "template 2" in draft.error and "^" in draft.error
    assert state.drafts["vqa"].text.endswith("Is it [open]?"), "the text with the error is kept"
    assert json.loads((root / "project.json").read_text())["templates"]["vqa"] == saved

    actions.add_extra(state, "itr", "a door left ajar", 1)
    with pytest.raises(ValueError, match="already there"):
        actions.add_extra(state, "itr", "a door left ajar", -1)
    with pytest.raises(ValueError, match="both polarities"):
        actions.add_extra(state, "itr", "open door", -1)  # the room template makes "open door" a +1 prompt
    assert load_project(root).extras("itr") == [("a door left ajar", 1)]
    actions.remove_extra(state, "itr", 0)
    assert load_project(root).extras("itr") == []


def test_scratch_project_lives_in_studio_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("STUDIO_HOME", str(tmp_path / "home"))
    s = AppState()
    project = actions.open_scratch(s)
    assert project.root == tmp_path / "home" / "untitled"
    assert "scratch project in" in s.origin and str(project.root) in s.origin
    upload_actions.upload(s, "a.png", png(1))
    assert [e.file for e in actions.open_scratch(AppState()).images] == ["a.png"], "kept between runs"


# --- a real viser server ------------------------------------------------------------------------------------------


def test_gallery_handles_follow_edits_on_a_real_server(tmp_path: Path) -> None:
    project = create_project(
        tmp_path / "p", positive="on", negative="off", template="light", model="tiny:itr"
    )
    for i in range(3):
        project.add_image(png(20 + i), f"l{i}.png", 1, "opt")
    project.save()
    with studio_app(project.root) as app:
        images = next(p for p in app.panels if type(p).__name__ == "ImagesPanel")
        assert [c.file for c in images.cards[:4]] == ["l0.png", "l1.png", "l2.png", None]
        assert images.cards[0].label.options == ("on", "off", "unlabelled")
        assert images.cards[1].image.label == "on · D_opt"
        assert "D_opt is unbalanced" in images.counts.content

        app.edit(None, "labels", actions.set_label, app.state, "l1.png", -1)
        assert images.cards[1].image.label == "off · D_opt"
        assert "D_opt: 2 on, 1 off" in app.header.content

        app.edit(None, "images", actions.delete_image, app.state, "l0.png")
        assert [c.file for c in images.cards[:3]] == ["l1.png", "l2.png", None]
        assert images.trash_folder.visible

        prompts = next(p for p in app.panels if type(p).__name__ == "PromptsPanel")
        assert "prompts" in prompts.views["itr"].status.content
        assert "uses these" in prompts.views["itr"].intro.content  # tiny:itr is an ITR model


# --- kills at random moments --------------------------------------------------------------------------------------

EDIT_LOOP = """
import sys
from studio.app import actions, upload_actions
from studio.app.state import AppState
s = AppState()
actions.open_project(s, sys.argv[1])
files = [e.file for e in s.project.images]
print("ready", flush=True)
i = 0
while True:
    f = files[i % len(files)]
    actions.set_label(s, f, (1, -1, None)[i % 3])
    actions.set_split(s, f, ("opt", "eval")[i % 2])
    actions.edit_templates(s, "itr", "{, a} [open, closed] door" + " " * (i % 7))
    i += 1
"""


def test_a_kill_at_any_moment_leaves_a_loadable_project(tmp_path: Path) -> None:
    project = create_project(
        tmp_path / "p", positive="open", negative="closed", template="room", model="tiny:itr"
    )
    for i in range(4):
        project.add_image(png(30 + i), f"k{i}.png", 1, "opt")
    project.save()
    rng = random.Random(0)
    for _ in range(4):
        proc = subprocess.Popen(
            [sys.executable, "-c", EDIT_LOOP, str(project.root)], cwd=REPO, stdout=subprocess.PIPE, text=True
        )
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(rng.uniform(0.05, 0.4))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        reloaded = load_project(project.root)  # raises on a torn or half-written file
        assert sorted(e.file for e in reloaded.images) == ["k0.png", "k1.png", "k2.png", "k3.png"]
        assert not reloaded.problems
        assert reloaded.templates("itr")[0].startswith("{, a} [open, closed] door")


def test_missing_weights_are_described_plainly_with_what_to_do():
    from studio.app.model_panel import ModelInfo, describe

    text = describe(
        ModelInfo("openclip:ViT-B-32/openai", "itr", False, "missing; looked for: /m/openclip/ViT-B-32")
    )
    assert "**No weights for this model on this machine.** Looked for: /m/openclip/ViT-B-32" in text
    assert "missing;" not in text and "What to do" in text


def test_an_edit_after_another_program_saved_is_refused_and_the_view_shows_the_disk(tmp_path: Path) -> None:
    project = create_project(
        tmp_path / "p", positive="on", negative="off", template="light", model="tiny:itr"
    )
    for i in range(2):
        project.add_image(png(40 + i), f"l{i}.png", 1, "opt")
    project.save()
    with studio_app(project.root) as app:
        images = next(p for p in app.panels if type(p).__name__ == "ImagesPanel")
        other = load_project(project.root)  # a second studio on the same folder
        other.set_label("l0.png", -1)
        other.save()
        app.edit(None, "labels", actions.set_label, app.state, "l1.png", None)
        on_disk = load_project(project.root)
        assert on_disk.find("l0.png").label == -1  # the other program's edit survives
        assert on_disk.find("l1.png").label == 1  # ours was refused, not half-applied
        assert app.state.project.find("l0.png").label == -1  # the app reloaded what is on disk
        assert images.cards[0].image.label == "off · D_opt"
        app.edit(None, "labels", actions.set_label, app.state, "l1.png", None)  # and can edit again
        assert load_project(project.root).find("l1.png").label is None


def test_export_tab_offers_all_without_a_tuning_run(tmp_path: Path) -> None:
    project = create_project(tmp_path / "p", template="refrigerator", model="tiny:itr")
    with studio_app(project.root) as app:
        export = next(p for p in app.panels if type(p).__name__ == "ExportPanel")
        export.setting.value = "OPT (the GA's weights)"
        assert export.export_btn.disabled and "ALL needs none" in export.run_md.content
        export.setting.value = "ALL (equal weights)"
        assert not export.export_btn.disabled


def test_two_tabs_typing_in_one_template_box_at_once_are_merged_key_by_key(tmp_path: Path) -> None:
    """Two tabs' template boxes (real viser handles) typed in at once, neither shown the other's keys: every key of
    both is in the project (issue 31: the later edit used to be refused, and its keys lost); a tab still for IDLE_S
    is pushed the merged text, a tab typing is never overwritten, and a push that crosses a keystroke is kept out
    of the box by the page (the push names the text it was made from). This test plays the pages."""
    from studio.app.prompts_panel import IDLE_S, Box
    from studio.app.text_merge import PUSH_MARK, base_tag

    project = create_project(tmp_path / "p", positive="open", negative="closed", template=None)
    project.vqa_templates[:] = ["Is the door [open, closed]?", "Is it [open, closed]?"]
    project.save()
    with studio_app(project.root) as app:
        prompts = next(p for p in app.panels if type(p).__name__ == "PromptsPanel")
        prompts.following = False  # this test plays the browser and the panel's clock itself
        shared = prompts.views["vqa"].shared
        start = shared.text
        boxes, page = {}, {}
        for n, name in enumerate(("A", "B", "idle")):
            boxes[name] = Box(app.server.gui.add_text(name, start))
            prompts.boxes[(n + 1, "vqa")] = boxes[name]
            shared.join(id(boxes[name]))
            page[name] = start

        def send(name: str) -> None:  # the page's value reaches the server: heard in order, then the callback
            boxes[name].handle.value = page[name]
            prompts._heard(boxes[name], page[name])
            prompts.typed(None, "vqa", page[name], boxes[name])

        def land(name: str) -> bool:  # a push reaches the page (studio.app.viser_page's rule); True if shown
            value = boxes[name].handle.value
            if PUSH_MARK not in value:
                return False
            text, base = value.split(PUSH_MARK)
            shown = base_tag(page[name]) == base
            if shown:
                page[name] = text
            send(name)  # the page says what it holds: the push, or its own text
            return shown

        for _ in range(6):  # A types at the end of line 1, B at the end of line 2, interleaved
            page["A"] = page["A"].replace("?\n", "a?\n")
            send("A")
            page["B"] = page["B"][:-1] + "b?"
            send("B")
            prompts.sync_boxes(time.monotonic())  # (the panel does this every 0.1 s)
            assert land("idle") or page["idle"] == shared.text  # the still box follows; A and B are typing
            assert PUSH_MARK not in boxes["A"].handle.value + boxes["B"].handle.value
        want = ["Is the door [open, closed]aaaaaa?", "Is it [open, closed]bbbbbb?"]
        assert load_project(project.root).vqa_templates == want
        assert page["idle"] == "\n".join(want)
        assert page["A"] != page["B"]  # neither overwritten while typing
        # once still, both are pushed the merged text
        assert prompts.sync_boxes(time.monotonic() + IDLE_S) == 2
        page["A"] = page["A"].replace("?\n", "x?\n", 1)  # but A types once more before its push lands
        send("A")
        assert not land("A") and land(
            "B"
        )  # A's page keeps its text (the push was made on another); B shows it
        assert page["A"] != page["B"]
        # A still lacks B's keys, B and the idle box lack A's x: all three pushed again, and all show it
        assert prompts.sync_boxes(time.monotonic() + 2 * IDLE_S + 1) == 3
        assert land("A") and land("B") and land("idle")
        want[0] = want[0].replace("?", "x?")
        assert page["A"] == page["B"] == page["idle"] == "\n".join(want) == shared.text
        assert all(rep.in_step and not rep.awaiting for rep in shared.replicas.values())
        page["A"] = page["A"] + "\nIs the hatch [open, closed]?"  # A types on what it was shown: saved
        send("A")
        assert load_project(project.root).vqa_templates == [*want, "Is the hatch [open, closed]?"]


def test_uploads_beyond_n_per_state_go_to_d_eval_and_the_message_says_so(tmp_path: Path) -> None:
    from studio.app.upload_notice import merge_reports, upload_message

    project = create_project(tmp_path / "p", positive="open", negative="closed", opt_per_state=2)
    project.save()
    s = AppState()
    actions.open_project(s, project.root)
    reports = [
        upload_actions.upload(s, f"u{i}.png", png(900 + i)) for i in range(6)
    ]  # unlabelled: 2N stay in D_opt
    splits = [e.split for e in load_project(project.root).images]
    assert splits == ["opt"] * 4 + ["eval"] * 2
    title, body, _ = upload_message(merge_reports(reports))
    assert title == "Added 6 images" and "4 to D_opt, 2 to D_eval" in body and "N per state" in body
    archive = io.BytesIO()
    with zipfile.ZipFile(archive, "w") as zf:  # labelled by folder: N of each state in D_opt
        for i in range(3):
            zf.writestr(f"open/o{i}.png", png(950 + i))
        zf.writestr("eval/closed/c0.png", png(960))  # a split the zip gives is kept
    report = upload_actions.upload(s, "more.zip", archive.getvalue())
    got = {e.file: e.split for e in load_project(project.root).images}
    assert [got[f] for f in report.added] == ["opt", "opt", "eval", "eval"]


def test_a_new_project_without_templates_says_the_next_step(tmp_path: Path, capsys) -> None:
    from studio.app.prompts_panel import no_templates
    from studio.cli import main

    assert main(["new", str(tmp_path / "n"), "--states", "open,closed"]) == 0
    out = capsys.readouterr().out
    assert "no prompts yet" in out and "Is the door [open, closed]?" in out and "refrigerator" in out
    assert "Type one per line" in no_templates("itr", "on", "off") and "on, off" in no_templates(
        "itr", "on", "off"
    )


def test_an_empty_project_disables_scoring_and_says_why(tmp_path: Path) -> None:
    project = create_project(tmp_path / "p", positive="open", negative="closed", model="tiny:itr")
    project.save()
    with studio_app(project.root) as app:
        scores = next(p for p in app.panels if type(p).__name__ == "ScoresPanel")
        assert scores.start_btn.disabled and "no images yet" in scores.ready_md.content
        app.edit(None, "images", upload_actions.upload, app.state, "a.png", png(70))
        assert scores.start_btn.disabled and "no ITR prompts yet" in scores.ready_md.content
        app.edit(
            None, "prompts", actions.edit_templates, app.state, "itr", "a photo of a [open, closed] door"
        )
        assert not scores.start_btn.disabled and scores.ready_md.content == ""


def test_tuning_is_disabled_until_each_state_has_a_label_in_d_opt(tmp_path: Path) -> None:
    project = create_project(
        tmp_path / "p", positive="open", negative="closed", template="room", model="tiny:itr"
    )
    for i in range(2):
        project.add_image(png(80 + i), f"t{i}.png", None, "opt")
    project.save()
    with studio_app(project.root) as app:
        tuning = next(p for p in app.panels if type(p).__name__ == "TuningPanel")
        assert tuning.run_btn.disabled and "no open image is labelled in D_opt" in tuning.ready_md.content
        app.edit(None, "labels", actions.set_label, app.state, "t0.png", 1)
        assert tuning.run_btn.disabled and "no closed image" in tuning.ready_md.content
        app.edit(None, "labels", actions.set_label, app.state, "t1.png", -1)
        assert not tuning.run_btn.disabled and tuning.ready_md.content == ""


def test_a_job_asked_for_in_a_busy_slot_does_not_start_and_the_first_runs_on(tmp_path: Path) -> None:
    """StudioApp.start_job, which every panel's Run/Score/Export button goes through: a busy slot (or one the job
    excludes) starts nothing and says so to the tab that asked; the running job is untouched."""
    import threading

    project = create_project(tmp_path / "p", positive="open", negative="closed")
    project.save()
    with studio_app(project.root) as app:
        gate, ran = threading.Event(), []
        assert app.start_job(None, "scores", "first", lambda job: gate.wait(30) and ran.append("first"))
        assert not app.start_job(None, "scores", "second", lambda job: ran.append("second"))
        assert not app.start_job(
            None, "tuning", "third", lambda job: ran.append("third"), exclusive_with=("scores",)
        )
        assert app.state.jobs.running("scores")
        gate.set()
        deadline = time.monotonic() + 30
        while app.state.jobs.running("scores") and time.monotonic() < deadline:
            time.sleep(0.05)
        assert ran == ["first"]
        assert app.start_job(None, "scores", "again", lambda job: ran.append("again"))
        deadline = time.monotonic() + 30
        while ran[-1] != "again" and time.monotonic() < deadline:
            time.sleep(0.05)
        assert ran == ["first", "again"]
