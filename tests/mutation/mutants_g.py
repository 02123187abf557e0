"""The second fresh mutation sample (issue 33, third round): the `g-…` mutants, over the code the second round
added. Kept beside tests/mutation/mutants.py (which holds the survivors' and the first sample's) and joined there
into MUTANTS; the runner is tests/mutation/run.py."""

from __future__ import annotations

from tests.mutation.mutants import JRN, NODE, OBJ, TRK, Mutant


def _g(id_: str, file: str, old: str, new: str, tests: tuple[str, ...], why: str) -> Mutant:
    return Mutant("g-" + id_, file, old, new, tests, why)


# `g-…`: the second fresh sample (issue 33, third round), over the code the second round added: K states (the
# objective, evaluate_k, the K-state tracker and the run core it shares), continuous progress (the method, the
# runtime, ProgressTracker), the node core, the atomic project commit, the run picker and D_opt balancing. Left out
# as equivalent: a run backdated to a streak of any side (`if streak is not None:`) — a streak on another side than
# the crossing never survives to a run's start (the frame that made it breaks the run, the next answered frame ends
# it), in either tracker.
OBJ_K_T = ("tests/test_objective_k.py",)
EV_K = "studio/tuning/evaluate_k.py"
EV_K_T = ("tests/test_evaluate_k.py",)
TRK_K_T = ("tests/test_tracker_k.py", "tests/test_tracker.py", "tests/test_tracker_properties.py")
CM = "studio/tuning/continuous.py"
CM_T = ("tests/test_continuous_method.py",)
PRG = "studio/runtime/progress.py"
CR_T = ("tests/test_continuous_runtime.py",)
COMMIT_T = ("tests/test_commit.py",)
RP = "studio/app/run_picker.py"
RP_T = ("tests/test_run_picker.py",)
BAL = "studio/app/balance.py"
BAL_T = ("tests/test_balance.py",)
NODE_T = ("tests/test_node_core.py", "tests/test_node_core_survivors.py")

FRESH2 = [
    # K states: the objective
    _g(
        "objk-count-tie",
        OBJ,
        "counts = np.count_nonzero(mu > 0, axis=-1)",
        "counts = np.count_nonzero(mu >= 0, axis=-1)",
        OBJ_K_T,
        "a K-state tie with the best rival counted right",
    ),
    _g(
        "objk-best-rival",
        OBJ,
        "mu = np.minimum.reduce(comp, axis=-2)",
        "mu = np.maximum.reduce(comp, axis=-2)",
        OBJ_K_T,
        "the margin over the weakest rival, not the best",
    ),
    _g(
        "objk-invalid",
        OBJ,
        "                d = np.where(self.valid, d, -1.0)",
        "                d = np.where(self.valid, d, 0.0)",
        (
            *OBJ_K_T,
            "tests/test_trust3_survivors.py::test_a_k_state_vqa_question_without_a_valid_answer_counts_against_the_labelled_state",
        ),
        "a VQA question without a valid answer costs nothing",
    ),
    _g(
        "objk-neighbour",
        OBJ,
        "d = own - e[(lab + c) % k, rows]",
        "d = own - e[(lab + 1) % k, rows]",
        OBJ_K_T,
        "every rival is the next state",
    ),
    _g(
        "objk-yes-share",
        OBJ,
        "raw = np.where(self.polarity[None, :] > 0, raw, 1.0 - raw)",
        "raw = np.where(self.polarity[None, :] > 0, raw, raw)",
        (
            *("tests/test_objective_k.py", "tests/test_evaluate_k.py"),
            "tests/test_trust3_survivors.py::test_k2_vqa_state_scores_read_a_negative_questions_share_back_as_its_yes_share",
        ),
        "K = 2 VQA state scores read a negative question's share as its yes share",
    ),
    # K states: evaluate_k
    _g(
        "evk-unsure-column",
        EV_K,
        "pred = np.where(pred < 0, k, pred)",
        "pred = np.where(pred < 0, 0, pred)",
        (
            *EV_K_T,
            "tests/test_trust3_survivors.py::test_an_unsure_k_state_verdict_lands_in_the_unsure_column_of_the_confusion_matrix",
        ),
        "an unsure K-state verdict counted as the first state",
    ),
    _g(
        "evk-binary-map",
        EV_K,
        "pred = np.where(pred > 0, 0, np.where(pred < 0, 1, 2))",
        "pred = np.where(pred > 0, 1, np.where(pred < 0, 0, 2))",
        EV_K_T,
        "the binary confusion matrix with its states swapped",
    ),
    _g(
        "evk-answered",
        EV_K,
        "float(np.mean(state[answered] == ye[answered]))",
        "float(np.mean(state == ye))",
        (
            *EV_K_T,
            "tests/test_trust3_survivors.py::test_k_state_accuracy_answered_leaves_the_unsure_images_out",
        ),
        "accuracy answered counts the unsure images",
    ),
    # the K-state tracker and the run core both trackers share
    _g(
        "ktrk-own-tie",
        TRK,
        "own = int(np.argmax(p)) if np.count_nonzero(p == p.max()) == 1 else -1",
        "own = int(np.argmax(p))",
        (
            *TRK_K_T,
            "tests/test_trust3_survivors.py::test_a_k_state_frame_tied_between_two_states_does_not_break_a_run",
        ),
        "a frame tied between two states says the first of them",
    ),
    _g(
        "ktrk-earns",
        TRK,
        "earns = bool(p[side] >= self.theta[side] and p[side] > 0.5)",
        "earns = True",
        TRK_K_T,
        "a K-state frame inside the band earns the run a frame and time",
    ),
    _g(
        "ktrk-streak",
        TRK,
        "past = np.flatnonzero((p >= self.theta) & (p > 0.5))",
        "past = np.flatnonzero(p > 0.5)",
        TRK_K_T,
        "the K-state backdating claims frames inside the band",
    ),
    _g(
        "core-min-frames",
        TRK,
        "if run.frames < MIN_FRAMES or run.held",
        "if run.frames < 1 or run.held",
        TRK_K_T,
        "one earning frame confirms a change",
    ),
    _g(
        "core-side-switch",
        TRK,
        "        if self._run is not None and self._run.side != side:\n            self._run = None\n",
        "",
        TRK_K_T,
        "a run on one side goes on when the smoothed p jumps to another state",
    ),
    # continuous progress: the method
    _g(
        "cm-rising",
        CM,
        "gain = np.where(cov > 0, cov * cov / b_var, 0.0)",
        "gain = cov * cov / b_var",
        CM_T,
        "a falling curve fits a rising sigmoid as well as a rising one",
    ),
    _g(
        "cm-flat",
        CM,
        "flat = span[..., 0] <= FLAT * np.maximum(1.0, np.abs(lo[..., 0]))",
        "flat = span[..., 0] < 0",
        CM_T,
        "a flat curve is normalised and fitted",
    ),
    _g(
        "cm-times",
        CM,
        "if not np.all(np.diff(times) > 0):",
        "if not np.all(np.diff(times) >= 0):",
        CM_T,
        "a clip with two frames at one time",
    ),
    _g(
        "cm-polarity",
        CM,
        "return [((w * self.polarity) @ c.sims.T) / safe for c in self.clips]",
        "return [(w @ c.sims.T) / safe for c in self.clips]",
        CM_T,
        "the start state's prompts weigh as the end state's",
    ),
    _g(
        "cm-zero-weights",
        CM,
        "bad = ~(w.sum(axis=-1) > 0)",
        "bad = w.sum(axis=-1) < 0",
        CM_T,
        "all-zero weights get a finite error",
    ),
    # continuous progress: the runtime and ProgressTracker
    _g(
        "cr-clip",
        "studio/recognizer/continuous.py",
        "return np.clip((np.asarray(scores, dtype=np.float64) - low) / (high - low), 0.0, 1.0)",
        "return (np.asarray(scores, dtype=np.float64) - low) / (high - low)",
        CR_T,
        "progress outside [0, 1]",
    ),
    _g(
        "pt-rearm",
        PRG,
        "if self.fired and self.progress < self.rearm_below:",
        "if self.fired and self.progress < -1.0:",
        CR_T,
        "events never re-arm after the progress falls back",
    ),
    _g(
        "pt-even-hold",
        PRG,
        "        elif len(ordered) % 2:",
        "        else:",
        CR_T,
        "an even window moves the value by its upper middle",
    ),
    _g(
        "pt-once",
        PRG,
        "if name not in self.fired and self.progress >= level:",
        "if self.progress >= level:",
        CR_T,
        "an event fires on every frame past its level",
    ),
    _g(
        "pt-backdate",
        PRG,
        "return max(self._times[0], t - self.lag_frames * dt)",
        "return t",
        CR_T,
        "a progress event is not backdated by the smoothing's lag",
    ),
    _g(
        "pt-odd-window",
        PRG,
        " or int(self.median_frames) % 2 == 0:",
        " or False:",
        CR_T,
        "an even median window is taken",
    ),
    _g(
        "pt-levels-sorted",
        PRG,
        " or levels != sorted(set(levels)):",
        ":",
        CR_T,
        "event levels out of order are taken",
    ),
    # the node core
    _g(
        "node-time-max",
        NODE,
        "last = max(lasts) if lasts else None",
        "last = min(lasts) if lasts else None",
        (
            *NODE_T,
            "tests/test_trust3_survivors.py::test_time_going_back_is_judged_against_the_newest_of_the_trackers_clocks",
        ),
        "time going back is judged against the older of the two trackers' clocks",
    ),
    _g(
        "node-health-window",
        "studio/runtime/node_options.py",
        "0 < self.health_window <= 3600",
        "0 < self.health_window",
        (*NODE_T, "tests/test_trust3_survivors.py::test_a_health_window_over_an_hour_is_refused_by_name"),
        "a health window over an hour is taken",
    ),
    _g(
        "node-compressed-topic",
        "studio/runtime/node_image.py",
        'if resolved_topic.rstrip("/").endswith("/compressed"):',
        "if False:",
        NODE_T,
        "a …/compressed topic is read as raw when nothing is offered yet",
    ),
    # the atomic project commit
    _g(
        "commit-second-name",
        JRN,
        "os.link(root / name, root / _was(ahead[name]), follow_symlinks=False)",
        "os.rename(root / name, root / _was(ahead[name]))",
        (
            *COMMIT_T,
            "tests/test_trust3_survivors.py::test_the_old_json_stays_readable_until_the_new_one_replaces_it",
        ),
        "the old JSON renamed aside: a reader finds no project.json mid-save",
    ),
    _g(
        "commit-undo-new",
        JRN,
        "            elif not os.path.lexists(root / ahead[name]):  # the file was new: this commit made it\n",
        "            elif False:\n",
        (
            *COMMIT_T,
            "tests/test_trust3_survivors.py::test_an_undone_commit_removes_the_new_file_it_had_renamed_in",
        ),
        "an undone commit leaves the new file it made",
    ),
    _g(
        "commit-files-only",
        JRN,
        "    if not moves and not files:\n        return\n",
        "    if not moves:\n        return\n",
        COMMIT_T,
        "a commit of files without moves writes nothing",
    ),
    _g(
        "commit-undo-failed",
        JRN,
        "    if failed:\n        return  # .commit.json stays",
        "    if False:\n        return  # .commit.json stays",
        (
            *COMMIT_T,
            "tests/test_trust3_survivors.py::test_a_commit_whose_undo_fails_keeps_its_journal_for_the_next_open",
        ),
        "a failed undo removes the journal the next open would finish from",
    ),
    # the run picker
    _g(
        "rp-finished",
        RP,
        "finished = [c for c in choices if not c.run.stopped]",
        "finished = list(choices)",
        RP_T,
        "a stopped run can be the default",
    ),
    _g(
        "rp-eval-first",
        RP,
        "return (ev if ev is not None else (opt if opt is not None else -1.0), opt if opt is not None else -1.0)",
        "return (opt if opt is not None else -1.0, ev if ev is not None else -1.0)",
        (*RP_T, "tests/test_trust3_survivors.py::test_the_picker_ranks_runs_by_d_eval_before_d_opt"),
        "runs ranked by D_opt before D_eval",
    ),
    _g(
        "rp-spec",
        RP,
        "if run.model_spec != spec:  # two specs may share a folder name",
        "if False:  # two specs may share a folder name",
        (
            *RP_T,
            "tests/test_trust3_survivors.py::test_the_picker_leaves_out_a_run_of_another_model_in_the_same_folder",
        ),
        "another model's run offered",
    ),
    _g(
        "rp-dup-label",
        RP,
        "        if label in seen:\n",
        "        if False:\n",
        (*RP_T, "tests/test_trust3_survivors.py::test_two_runs_that_read_alike_get_two_labels"),
        "two runs under one label",
    ),
    # D_opt balancing
    _g(
        "bal-newest-out",
        BAL,
        "out = free_opt[-excess:] if excess <= len(free_opt) else free_opt",
        "out = free_opt[:excess] if excess <= len(free_opt) else free_opt",
        BAL_T,
        "balancing moves the oldest D_opt images out, not the newest",
    ),
    _g(
        "bal-pins",
        BAL,
        "free_opt = [e for e in in_opt if e.file not in pins]",
        "free_opt = list(in_opt)",
        (*BAL_T, "tests/test_trust3_survivors.py::test_balancing_never_moves_a_pinned_image_out_of_d_opt"),
        "a pinned image moved out of D_opt",
    ),
    _g(
        "bal-at-least-one",
        BAL,
        'return max(1, int(project.settings.get("opt_per_state", DEFAULT_PER_STATE)))',
        'return int(project.settings.get("opt_per_state", DEFAULT_PER_STATE))',
        (
            *BAL_T,
            "tests/test_trust3_survivors.py::test_a_per_state_count_of_zero_still_keeps_one_image_of_each_state",
        ),
        "N = 0 per state taken",
    ),
]
