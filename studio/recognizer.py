"""The recognizer JSON: what leaves the studio for the robot.

One file holds everything prediction needs and everything a person needs to trust it: the model and the checksum
of its weights, the preprocessing and augmentation contract, the prompts with their tuned weights, the decision
rule, and a model card. For ITR the weighted prompts are folded into one direction d = Σ p_i w_i q_i / Σ w_i,
stored bit-exactly (little-endian float32, base64), so a robot runs only the image encoder and one dot product
per RGB-shifted copy, whatever the number of prompts.

This module is the one name callers import (`from studio import recognizer as rec`); the work lives in modules
with one job each, in the order they depend on one another:

- studio.recognizer_format: the version, the words, RecognizerError, the folded direction and the rules it names;
- studio.recognizer_migrate: schema 1 → 2 → 3, one step at a time;
- studio.recognizer_validate: the hand checks and the shipped JSON Schema;
- studio.recognizer_io: reading and writing files;
- studio.recognizer_build: assembling a document, its model card and summary;
- studio.recognizer_export: freezing a tuning run (pruning, calibration) or ALL from the templates.

It stays importable without the studio's tuning extras (viser, deap, diskcache): the runtime loads and validates
through it. Building from a tuning run imports the tuning modules lazily.
"""

from __future__ import annotations

from studio import decision as dec  # noqa: F401  (rec.dec, as before the split)
from studio.recognizer_build import TINY_NOTE, build, model_card, prompt_dict, summary, utc_now
from studio.recognizer_export import (
    PRUNE_BELOW,
    PRUNE_TOLERANCE,
    Pruning,
    build_all_untuned,
    build_from_run,
    export_project,
    prune_questions,
)
from studio.recognizer_format import (
    AUGMENTATION,
    KINDS,
    RULES,
    SCHEMA_PATH,
    SCHEMA_VERSION,
    SEEDING,
    SETTINGS,
    THRESHOLDS,
    TRACKING_FIELDS,
    VQA_SCORES,
    RecognizerError,
    decide,
    decode_direction,
    encode_direction,
    fold_direction,
    itr_scores,
    vqa_scores,
    yes_shares,
)
from studio.recognizer_io import MAX_FILE_BYTES, load_document, parse_document, save, to_json
from studio.recognizer_migrate import MIGRATIONS, migrate
from studio.recognizer_validate import (
    MAX_N_RAND,
    MAX_PROMPT_CHARS,
    MAX_PROMPTS,
    _schema_errors,  # noqa: F401  (the tests check the shipped schema through it)
    check_fields,
    check_ranges,
    validate,
)

__all__ = [
    "AUGMENTATION",
    "KINDS",
    "MAX_FILE_BYTES",
    "MAX_N_RAND",
    "MAX_PROMPTS",
    "MAX_PROMPT_CHARS",
    "MIGRATIONS",
    "PRUNE_BELOW",
    "PRUNE_TOLERANCE",
    "RULES",
    "SCHEMA_PATH",
    "SCHEMA_VERSION",
    "SEEDING",
    "SETTINGS",
    "THRESHOLDS",
    "TINY_NOTE",
    "TRACKING_FIELDS",
    "VQA_SCORES",
    "Pruning",
    "RecognizerError",
    "build",
    "build_all_untuned",
    "build_from_run",
    "check_fields",
    "check_ranges",
    "decide",
    "decode_direction",
    "encode_direction",
    "export_project",
    "fold_direction",
    "itr_scores",
    "load_document",
    "migrate",
    "model_card",
    "parse_document",
    "prompt_dict",
    "prune_questions",
    "save",
    "summary",
    "to_json",
    "utc_now",
    "validate",
    "vqa_scores",
    "yes_shares",
]
