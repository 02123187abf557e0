"""The tests `make test-fast` leaves out: marked `slow` here, in one table, rather than in each file (the owners of
those files keep adding tests; a new slow test is added here, with its time). `make test` runs them all (CI
does), `make test-fast` (-m "not slow and not browser and not models") is the inner loop (949 of 1 057 tests on
2026-12-21; its time on a quiet machine was not measured in that session: docs/benchmarks.md).

An entry is a file (every test in it) or file::function (every parameter of it). The times are from
`python -m tests.timing` over a `make test` run (tests/timing.py; docs/benchmarks.md gives the run and its load);
tests/test_workers.py checks that each entry still names a file and function that exist. Tests marked
`@pytest.mark.slow` in their own file count too.
"""

from __future__ import annotations

SLOW: dict[str, str] = {
    # whole files: real middleware, clusters, subprocesses, wheels, the simulator
    "tests/test_ros1.py": "a real roscore, roslaunch and node processes",
    "tests/test_ros2.py": "real rclpy nodes in child processes",
    "tests/test_scores_ray.py": "a local Ray cluster and its actors",
    "tests/test_packaging.py": "builds the wheel and installs it into a fresh venv",
    "tests/test_sim_patrol.py": "MuJoCo patrols of the simulated robot",
    "tests/test_sim_render.py": "MuJoCo renders of every station",
    "tests/test_small_itr.py": "MobileCLIP2-S0 with random weights, end to end",
    # single tests, from `python -m tests.timing` over a `make test` cut short at load 20–30 (2026-12-21, times
    # there; several times the quiet machine's): each spawns studio processes or runs many GA or bench fits
    "tests/test_cli_limits.py::test_tune_that_cannot_save_its_run_says_so_and_keeps_the_result": "230 s",
    "tests/test_cli_limits.py::test_score_on_a_full_disk_says_so_without_a_traceback": "126 s",
    "tests/test_cli.py::test_help_runs_for_the_command_and_each_subcommand": "108 s, a process per subcommand",
    "tests/test_download.py::test_studio_score_downloads_through_the_hub_and_prints_progress_lines": "a studio process",
    "tests/test_download.py::test_the_app_score_job_shows_the_download_and_then_scores": "52 s",
    "tests/test_ga.py::test_fast_reaches_at_least_the_fitness_of_deap": "102 s, DEAP over seeds",
    "tests/test_ga.py::test_on_flat_fitness_both_engines_leave_the_same_gene_distribution": "53 s",
    "tests/test_ga.py::test_on_a_planted_problem_both_engines_climb_alike_over_seeds": "37 s",
    "tests/test_ga.py::test_runs_made_together_are_the_runs_made_alone": "22 s",
    "tests/test_decision.py::test_the_offset_is_chosen_only_where_it_predicts_better": "97 s",
    "tests/test_decision.py::test_error_upper_bound_is_clopper_pearson": "30 s",
    "tests/test_decision.py::test_the_promise_holds_on_fresh_draws_for_9_recognizers_in_10": "20 s, 500 bench fits",
    # the heaviest of the rest, from the merged suite's run (2026-12-21 19:31, load 4–9; `make test-fast` took 153 s
    # with them while a bench ran beside it, and 112 s without them on the quiet machine, 2026-12-21 20:12):
    # processes under a disk or memory limit, a child without the studio's extras, an app job beside the CLI
    "tests/test_zip_memory.py::test_a_zip_of_large_legal_images_is_committed_one_member_at_a_time": "24 s",
    "tests/test_onnx_files.py::test_export_onnx_on_a_full_disk_names_the_file_and_keeps_the_recognizer": "15 s",
    "tests/test_onnx_files.py::test_a_tiny_models_first_build_on_a_full_disk_names_the_file": "12 s",
    "tests/test_app_jobs.py::test_one_reads_the_same_and_counts_the_same_prompts_in_the_app_and_the_cli": "13 s",
    "tests/test_watch.py::test_watch_runs_without_the_studio_extras": "11 s, a child with the extras blocked",
    "tests/test_runtime_isolation.py::test_blocked_runtime_imports_none_of_the_studio_extras": "11 s, a child",
    "tests/test_active.py::test_studio_suggest_cli_lists_n_images": "9 s, a studio process",
    "tests/test_download.py::test_studio_score_against_such_a_hub_exits_non_zero_and_touches_no_file_outside_the_cache": "7 s",
    "tests/test_onnx_files.py::test_the_exporter_writes_one_self_contained_file_where_the_size_allows": "7 s",
    "tests/test_onnx_scoring.py::test_the_tower_is_exported_once_and_a_changed_file_is_made_again": "7 s",
}


def is_slow(nodeid: str) -> bool:
    """Whether a collected test's node id (file::function[params]) is in the table."""
    file, _, rest = nodeid.partition("::")
    function = rest.split("[", 1)[0].split("::")[-1]
    return file in SLOW or f"{file}::{function}" in SLOW
