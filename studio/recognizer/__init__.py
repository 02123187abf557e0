"""The recognizer JSON: what leaves the studio for the robot, and the only part of the studio a robot reads.

One file holds everything prediction needs and everything a person needs to trust it: the model and the checksum
of its weights, the preprocessing and augmentation contract, the prompts with their tuned weights, the decision
rule, and a model card. For ITR the weighted prompts are folded into one direction d = Σ p_i w_i q_i / Σ w_i,
stored bit-exactly (little-endian float32, base64), so a robot runs only the image encoder and one dot product
per RGB-shifted copy, whatever the number of prompts.

This package is the file FORMAT only, in modules with one job each, in the order they depend on one another:

- format: the version, the words, RecognizerError, the folded direction and the rules it names;
- migrate: schema 1 → 2 → 3, one step at a time;
- validate: the hand checks and the shipped JSON Schema (schema.json);
- io: reading and writing files.

Making a recognizer (assembling a document, its model card, freezing a tuning run) is tuning's work:
studio.tuning.freeze and studio.tuning.export. The runtime imports this package and never those.
"""

from __future__ import annotations

from studio.recognizer.format import (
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
    decode_direction,
    encode_direction,
    fold_direction,
    itr_scores,
    vqa_scores,
    yes_shares,
)
from studio.recognizer.io import MAX_FILE_BYTES, load_document, parse_document, save, to_json
from studio.recognizer.migrate import MIGRATIONS, migrate
from studio.recognizer.validate import (
    MAX_N_RAND,
    MAX_PROMPT_CHARS,
    MAX_PROMPTS,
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
    "RULES",
    "SCHEMA_PATH",
    "SCHEMA_VERSION",
    "SEEDING",
    "SETTINGS",
    "THRESHOLDS",
    "TRACKING_FIELDS",
    "VQA_SCORES",
    "RecognizerError",
    "check_fields",
    "check_ranges",
    "decode_direction",
    "encode_direction",
    "fold_direction",
    "itr_scores",
    "load_document",
    "migrate",
    "parse_document",
    "save",
    "to_json",
    "validate",
    "vqa_scores",
    "yes_shares",
]
