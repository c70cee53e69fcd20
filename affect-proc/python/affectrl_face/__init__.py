"""Python side of affectrl's live affect source: frames from a camera, a video or
a folder of images (``FrameSource``), and a face expression classifier
(``Classifier``: BlazeFace or OpenCV Haar face detection + fer's quantised
FER2013 model on LiteRT), fully offline on the CPU. See affect-proc/python/README.md."""

from .classifier import (
    DEFAULT_DETECTOR,
    DETECTORS,
    EXPRESSIONS,
    Classifier,
    ModelFileError,
    dominant,
    find_fer_model,
    find_haar_cascade,
    letterbox,
    validate_frame,
)
from .source import IMAGE_EXTENSIONS, FrameSource, SourceError

__all__ = [
    "DEFAULT_DETECTOR",
    "DETECTORS",
    "EXPRESSIONS",
    "Classifier",
    "ModelFileError",
    "dominant",
    "find_fer_model",
    "find_haar_cascade",
    "letterbox",
    "validate_frame",
    "IMAGE_EXTENSIONS",
    "FrameSource",
    "SourceError",
]
