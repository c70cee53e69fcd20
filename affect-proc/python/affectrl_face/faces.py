"""Reading a face set for the ``faces:DIR`` affect source: every image of the set is
shown to the classifier once, in one call from Rust (affect-proc ``faces.rs``), and
the readings are kept. The classifier is a pure function of the image (BlazeFace
or Haar detection and the LiteRT model on one thread, no state between calls), so the
reading of an image drawn on a judged step is the one it would give if shown again;
classifying once makes the source fast and its numbers the same in every process.
"""

from __future__ import annotations

import time
from typing import List, Sequence, Tuple

import cv2

from .classifier import DEFAULT_DETECTOR, EXPRESSIONS, Classifier

__all__ = ["ImageError", "classify_files"]


class ImageError(RuntimeError):
    """An image of a face set cannot be read; the message names the file."""


def classify_files(
    paths: Sequence[str],
    *,
    detector: str = DEFAULT_DETECTOR,
    detect_width: int = 320,
    num_threads: int = 1,
) -> Tuple[List[Tuple[bool, Tuple[float, ...]]], float]:
    """Classify the image files ``paths`` (in order) with one ``Classifier`` (its
    ``detector``, ``detect_width`` and ``num_threads``).

    Returns ``(readings, classify_s)``: per file ``(face, intensities)`` with the
    intensities in ``EXPRESSIONS`` order (all 0 without a face), and the seconds
    spent reading and classifying (the classifier's construction excluded). A file
    that does not decode raises ``ImageError`` naming it.
    """
    clf = Classifier(detector=detector, detect_width=detect_width, num_threads=num_threads)
    out: List[Tuple[bool, Tuple[float, ...]]] = []
    started = time.perf_counter()
    for p in paths:
        frame = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if frame is None:
            raise ImageError(f"{p}: not a readable image")
        r = clf.classify(frame)
        out.append((bool(r["face"]), tuple(float(r["intensities"][n]) for n in EXPRESSIONS)))
    return out, time.perf_counter() - started
