"""An example user classifier for ``--affect python:MODULE:FUNCTION``:

    --affect python:affectrl_face.example_user_classifier:classify

It follows the contract in affect-proc/python/README.md: one call per frame,
``classify(frame)`` with ``frame`` an HxWx3 uint8 BGR numpy array, returning a
mapping of expression name -> intensity in [0, 1] that includes at least
``happy``, ``fear`` and ``neutral``. This one wraps the built-in Classifier
(created on first use) and returns all seven fer expressions; with no face in
the frame every intensity is 0.
"""

from __future__ import annotations

from typing import Dict, Optional

import numpy as np

from .classifier import EXPRESSIONS, Classifier

_classifier: Optional[Classifier] = None


def classify(frame: np.ndarray) -> Dict[str, float]:
    """Expression intensities of the most confident face in ``frame``."""
    global _classifier
    if _classifier is None:
        _classifier = Classifier()
    result = _classifier.classify(frame)
    return {name: float(result["intensities"][name]) for name in EXPRESSIONS}
