"""The order in which `make test` hands test files to its xdist workers: the longest first.

Under `--dist loadfile` each file is one unit of work and a worker takes the next unit when it is free, so the run
ends when the last long file does: a long file that starts late leaves the other worker idle at the end
(pytest-xdist's own order, the files with the most tests first, hands the few-test, long browser files out last:
the timing run of 2026-12-21 reached them after 1 364 other tests). Handed out longest first, the files fill both workers evenly (the
longest-processing-time rule). tests/conftest.py sorts the collected items by the times below and turns off
xdist's own reordering (`--loadscope-reorder`).

A file missing from the table (a new one) goes first: it may be long, and a short file first costs nothing. The
order inside a file is untouched. The times only order the files; nothing asserts them. Regenerate the table from
a `make test` run timed with tests/timing.py:

    STUDIO_TEST_TIMES=t.jsonl python -m pytest -q -m "not models" -n auto --dist loadfile -p tests.timing
    python -m tests.schedule t.jsonl        # prints FILE_SECONDS for this file
"""

from __future__ import annotations

import sys
from collections import defaultdict

#: seconds per file (setup, call and teardown of all its tests) in a timed `make test`; see the module docstring.
#: 2026-12-21, load 10-30 (several engineers' suites): this branch's run for the files it reached, main's for the rest, an earlier run
#: cut short for the browser files; regenerated from this branch's full run where it says so in git log.
FILE_SECONDS: dict[str, float] = {
    "tests/test_ros2.py": 363.9,
    "tests/browser/test_app_stress.py": 362.0,
    "tests/test_ros1.py": 321.7,
    "tests/browser/test_app_layout.py": 297.0,
    "tests/browser/test_app_tuning.py": 278.3,
    "tests/test_onnx_files.py": 261.9,
    "tests/browser/test_app_labelling.py": 214.3,
    "tests/browser/test_app_tabs.py": 210.8,
    "tests/test_onnx_scoring.py": 200.9,
    "tests/test_small_itr.py": 198.9,
    "tests/browser/test_app_concurrent.py": 193.8,
    "tests/browser/test_app_prompts.py": 169.9,
    "tests/browser/test_app_uploads.py": 156.5,
    "tests/test_scores.py": 154.6,
    "tests/browser/test_app_robot.py": 153.0,
    "tests/browser/test_app_scores.py": 152.2,
    "tests/test_app_jobs.py": 145.7,
    "tests/test_scores_ray.py": 143.2,
    "tests/test_download.py": 138.3,
    "tests/test_recognizer.py": 122.3,
    "tests/browser/test_app_images.py": 117.6,
    "tests/test_node_core.py": 104.7,
    "tests/test_cli_limits.py": 87.7,
    "tests/browser/test_app_split.py": 87.3,
    "tests/test_active.py": 84.3,
    "tests/test_openclip_fastload.py": 81.2,
    "tests/browser/test_app_messages.py": 78.0,
    "tests/browser/test_app_grid.py": 76.8,
    "tests/test_bench_speed.py": 75.2,
    "tests/test_zip_memory.py": 69.9,
    "tests/test_models.py": 67.9,
    "tests/test_watch.py": 66.4,
    "tests/test_app_vqa_score.py": 66.1,
    "tests/test_sim_patrol.py": 65.8,
    "tests/browser/test_app_busy.py": 61.3,
    "tests/browser/test_app_names.py": 59.7,
    "tests/test_packaging.py": 57.2,
    "tests/test_continuous_method.py": 53.2,
    "tests/test_evaluate.py": 50.8,
    "tests/test_sim_render.py": 50.6,
    "tests/test_vqa_score.py": 47.0,
    "tests/test_ga.py": 39.7,
    "tests/test_decision.py": 39.4,
    "tests/test_runtime_isolation.py": 38.3,
    "tests/test_sources.py": 37.1,
    "tests/test_models_registry.py": 36.1,
    "tests/browser/test_browser_k_states.py": 33.8,
    "tests/test_trust.py": 31.2,
    "tests/test_continuous_clips.py": 29.2,
    "tests/test_cli_k.py": 28.4,
    "tests/test_light_runtime.py": 27.6,
    "tests/test_commit.py": 27.3,
    "tests/test_states.py": 26.9,
    "tests/test_app_state.py": 24.0,
    "tests/test_int8_export.py": 23.8,
    "tests/test_gui_guard.py": 22.7,
    "tests/test_limits.py": 21.6,
    "tests/test_import_graph.py": 20.8,
    "tests/test_node_packaging.py": 20.7,
    "tests/test_project.py": 19.1,
    "tests/test_runtime.py": 17.5,
    "tests/test_watch_skips.py": 16.1,
    "tests/test_objective_k.py": 15.9,
    "tests/test_decode_budget.py": 15.6,
    "tests/test_hf_vlm.py": 14.3,
    "tests/test_text_context.py": 14.2,
    "tests/test_onnx_ops.py": 13.1,
    "tests/browser/test_app_cross_origin.py": 11.9,
    "tests/test_weights_probe.py": 11.4,
    "tests/test_app_room.py": 10.8,
    "tests/test_runtime_k.py": 10.7,
    "tests/test_viser_patches.py": 10.0,
    "tests/test_golden_k.py": 9.5,
    "tests/test_journal_trust.py": 8.6,
    "tests/test_untrusted_files.py": 8.1,
    "tests/test_app_k_states.py": 8.0,
    "tests/test_app_security.py": 7.0,
    "tests/test_cli.py": 5.9,
    "tests/test_xdist_reports.py": 5.7,
    "tests/test_golden_vqa.py": 5.6,
    "tests/test_sim_k.py": 5.5,
    "tests/test_non_utf8_names.py": 5.2,
    "tests/test_cache_trust.py": 4.8,
    "tests/test_node_core_survivors.py": 4.7,
    "tests/test_labelling_actions.py": 4.5,
    "tests/test_tracker_properties.py": 3.7,
    "tests/test_golden_v3.py": 3.3,
    "tests/test_balance.py": 3.2,
    "tests/test_golden_v4.py": 3.0,
    "tests/test_sim_patrol_k.py": 2.9,
    "tests/test_binary_unchanged.py": 2.4,
    "tests/test_prompts.py": 2.2,
    "tests/test_heatmap.py": 2.2,
    "tests/test_tracker.py": 2.1,
    "tests/test_trust_calibration.py": 1.4,
    "tests/test_project_links.py": 1.4,
    "tests/test_workers.py": 1.2,
    "tests/test_runs.py": 1.2,
    "tests/test_golden.py": 1.2,
    "tests/test_evaluate_k.py": 1.0,
    "tests/test_upload_batch.py": 1.0,
    "tests/test_trust_survivors.py": 1.0,
    "tests/test_tracker_k.py": 0.9,
    "tests/test_recognizer_limits.py": 0.7,
    "tests/test_threads.py": 0.7,
    "tests/test_guard_headers.py": 0.6,
    "tests/test_continuous_runtime.py": 0.6,
    "tests/test_readme.py": 0.6,
    "tests/test_text_merge.py": 0.5,
    "tests/test_watch_collect.py": 0.5,
    "tests/test_objective.py": 0.3,
    "tests/test_run_picker.py": 0.3,
    "tests/test_augment.py": 0.3,
    "tests/test_answers.py": 0.2,
    "tests/test_first_steps.py": 0.1,
    "tests/test_zip_budget.py": 0.1,
    "tests/test_sim_scene.py": 0.1,
    "tests/test_atomic.py": 0.1,
    "tests/test_grid.py": 0.0,
    "tests/test_random_weights_note.py": 0.0,
}


def file_of(nodeid: str) -> str:
    return nodeid.split("::", 1)[0]


def order(nodeids: list[str], seconds: dict[str, float] | None = None) -> list[int]:
    """Indices of `nodeids` with whole files longest first (unknown files first of all, in their collection
    order), each file's tests in their own order. Deterministic: every worker must collect the same list."""
    seconds = FILE_SECONDS if seconds is None else seconds
    first_seen: dict[str, int] = {}
    for i, nodeid in enumerate(nodeids):
        first_seen.setdefault(file_of(nodeid), i)

    def key(i: int) -> tuple[float, int, int]:
        file = file_of(nodeids[i])
        return (-seconds.get(file, float("inf")), first_seen[file], i)

    return sorted(range(len(nodeids)), key=key)


def file_seconds(path: str) -> dict[str, float]:
    """Seconds per file from a tests/timing.py record (each phase counted once, as `python -m tests.timing` does)."""
    import json

    phases: dict[tuple[str, str], float] = {}
    with open(path, encoding="utf-8") as fh:
        for raw in fh:
            row = json.loads(raw)
            if "s" in row:  # (not the per-test "cpu" lines)
                phases[(row["id"], row["when"])] = row["s"]
    per_file: dict[str, float] = defaultdict(float)
    for (nodeid, _), s in phases.items():
        per_file[file_of(nodeid)] += s
    return dict(per_file)


if __name__ == "__main__":
    table = file_seconds(sys.argv[1])
    print("FILE_SECONDS: dict[str, float] = {")
    for file, s in sorted(table.items(), key=lambda x: (-x[1], x[0])):
        print(f'    "{file}": {s:.1f},')
    print("}")
