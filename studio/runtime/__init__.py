"""What a robot runs: load recognizer JSON files and predict states from camera images.

The package is the robot side of the studio and never imports its extras (viser, deap, diskcache): a robot installs
the base package only. `predict` holds the recognizers, `scorers` the models they run on and `stages` the steps of
a prediction; the tracker, stream sources, ROS node and other back ends live beside them, each in its own module.
"""

from studio.runtime.predict import Prediction, RandomWeightsWarning, Recognizer, RecognizerSet
from studio.runtime.scorers import scorer_for, shared_scorer
from studio.runtime.stages import (
    as_rgb,
    copies_for,
    embed_copies,
    image_embeddings,
    parsed_answers,
    vqa_answers,
    vqa_shares,
)
from studio.runtime.tracker import Event, StateTracker, TrackedSet, TrackerSettings

__all__ = [
    "Event",
    "Prediction",
    "RandomWeightsWarning",
    "Recognizer",
    "RecognizerSet",
    "StateTracker",
    "TrackedSet",
    "TrackerSettings",
    "as_rgb",
    "copies_for",
    "embed_copies",
    "image_embeddings",
    "parsed_answers",
    "scorer_for",
    "shared_scorer",
    "vqa_answers",
    "vqa_shares",
]
