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
#: 2026-12-21 22:09, the README's command in the main checkout on the quiet machine (load 0.5 at the start, nothing
#: else running; 2 059 tests, 9 min 15 s, 764 s of CPU; the two wheel tests failed on a PYTHONPATH artefact since
#: fixed, so their times are short by about 20 s).
FILE_SECONDS: dict[str, float] = {
    "tests/test_ros2.py": 105.8,
    "tests/test_ros1.py": 100.7,
    "tests/browser/test_app_tuning.py": 63.3,
    "tests/test_scores_ray.py": 62.7,
    "tests/test_small_itr.py": 43.0,
    "tests/browser/test_app_tabs.py": 41.2,
    "tests/browser/test_app_images.py": 36.3,
    "tests/browser/test_app_uploads.py": 31.3,
    "tests/test_onnx_files.py": 29.9,
    "tests/browser/test_app_concurrent.py": 28.2,
    "tests/browser/test_app_robot.py": 27.6,
    "tests/browser/test_app_cross_origin.py": 26.8,
    "tests/browser/test_app_layout.py": 26.1,
    "tests/test_onnx_scoring.py": 25.3,
    "tests/test_download.py": 25.1,
    "tests/browser/test_app_prompts.py": 22.6,
    "tests/browser/test_app_stress.py": 22.5,
    "tests/browser/test_app_results_table.py": 20.7,
    "tests/browser/test_app_grid.py": 18.1,
    "tests/browser/test_browser_continuous.py": 17.0,
    "tests/test_app_jobs.py": 16.2,
    "tests/test_zip_memory.py": 14.8,
    "tests/test_cli_limits.py": 14.4,
    "tests/test_eval_export_parity.py": 14.2,
    "tests/browser/test_app_labelling.py": 13.9,
    "tests/browser/test_app_scores.py": 11.1,
    "tests/browser/test_app_messages.py": 10.3,
    "tests/test_watch.py": 9.9,
    "tests/test_weights_probe.py": 8.2,
    "tests/test_sim_render.py": 7.9,
    "tests/test_active.py": 7.8,
    "tests/test_openclip_fastload.py": 7.6,
    "tests/test_runtime_isolation.py": 7.6,
    "tests/test_sim_patrol.py": 7.0,
    "tests/browser/test_app_split.py": 6.9,
    "tests/test_onnx_ops.py": 6.2,
    "tests/browser/test_app_busy.py": 5.9,
    "tests/browser/test_browser_k_states.py": 5.8,
    "tests/browser/test_app_names.py": 5.8,
    "tests/test_evaluate.py": 5.4,
    "tests/test_bench_speed.py": 5.2,
    "tests/test_vqa_score.py": 4.7,
    "tests/test_continuous_method.py": 4.4,
    "tests/test_light_runtime.py": 3.8,
    "tests/test_import_graph.py": 3.6,
    "tests/test_decision.py": 3.5,
    "tests/test_runtime_k.py": 3.4,
    "tests/test_models_registry.py": 3.4,
    "tests/test_int8_export.py": 3.4,
    "tests/test_continuous_clips.py": 3.3,
    "tests/test_gui_guard.py": 3.2,
    "tests/test_sources.py": 3.1,
    "tests/test_ga.py": 3.1,
    "tests/test_models.py": 2.9,
    "tests/test_limits.py": 2.7,
    "tests/test_watch_skips.py": 2.7,
    "tests/test_states.py": 2.7,
    "tests/test_packaging.py": 2.5,
    "tests/test_node_packaging.py": 2.5,
    "tests/test_node_core.py": 2.5,
    "tests/test_commit.py": 2.3,
    "tests/test_app_state.py": 2.2,
    "tests/test_app_k_states.py": 2.2,
    "tests/test_decode_budget.py": 2.2,
    "tests/test_journal_trust.py": 2.1,
    "tests/test_scores.py": 2.0,
    "tests/test_objective_k.py": 1.9,
    "tests/test_trust.py": 1.8,
    "tests/test_app_vqa_score.py": 1.8,
    "tests/test_app_continuous.py": 1.7,
    "tests/test_hf_vlm.py": 1.7,
    "tests/test_project.py": 1.7,
    "tests/test_random_weights_note.py": 1.5,
    "tests/test_viser_patches.py": 1.5,
    "tests/test_app_room.py": 1.4,
    "tests/test_tracker_properties.py": 1.3,
    "tests/test_text_merge.py": 1.3,
    "tests/test_recognizer.py": 1.2,
    "tests/test_xdist_reports.py": 1.2,
    "tests/test_untrusted_files.py": 1.2,
    "tests/test_cli_k.py": 1.0,
    "tests/test_text_context.py": 0.9,
    "tests/test_cli.py": 0.9,
    "tests/test_trust_calibration.py": 0.7,
    "tests/test_node_core_survivors.py": 0.7,
    "tests/test_sim_k.py": 0.6,
    "tests/test_runtime.py": 0.6,
    "tests/test_app_security.py": 0.6,
    "tests/test_sim_patrol_k.py": 0.6,
    "tests/test_cache_trust.py": 0.5,
    "tests/test_trust3_survivors.py": 0.5,
    "tests/test_golden_vqa.py": 0.5,
    "tests/test_golden_k.py": 0.5,
    "tests/test_balance.py": 0.4,
    "tests/test_tracker_k.py": 0.3,
    "tests/test_golden_v3.py": 0.3,
    "tests/test_non_utf8_names.py": 0.3,
    "tests/test_prompts.py": 0.3,
    "tests/test_upload_batch.py": 0.3,
    "tests/test_binary_unchanged.py": 0.2,
    "tests/test_heatmap.py": 0.2,
    "tests/test_labelling_actions.py": 0.2,
    "tests/test_gpu.py": 0.2,
    "tests/test_workers.py": 0.2,
    "tests/test_recognizer_limits.py": 0.2,
    "tests/test_threads.py": 0.2,
    "tests/test_golden.py": 0.2,
    "tests/test_golden_v4.py": 0.1,
    "tests/test_tracker.py": 0.1,
    "tests/test_evaluate_k.py": 0.1,
    "tests/test_runs.py": 0.1,
    "tests/test_watch_collect.py": 0.1,
    "tests/test_readme.py": 0.1,
    "tests/test_project_links.py": 0.1,
    "tests/test_trust_survivors.py": 0.1,
    "tests/test_guard_headers.py": 0.1,
    "tests/test_run_picker.py": 0.0,
    "tests/test_big_image.py": 0.0,
    "tests/test_continuous_runtime.py": 0.0,
    "tests/test_zip_budget.py": 0.0,
    "tests/test_objective.py": 0.0,
    "tests/test_sim_scene.py": 0.0,
    "tests/test_answers.py": 0.0,
    "tests/test_first_steps.py": 0.0,
    "tests/test_augment.py": 0.0,
    "tests/test_atomic.py": 0.0,
    "tests/test_grid.py": 0.0,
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
