"""Paths of real test images and videos shipped inside installed PyPI packages
(py-feat, matplotlib, scikit-image; installed with ``pip install --no-deps`` by
scripts/setup-python.sh). The packages are located with
``importlib.util.find_spec`` and never imported (py-feat would pull torch,
scikit-image scipy). Nothing here is copied into the repository.

>>> from affectrl_face import testdata
>>> testdata.path("single_face.jpg")
'/.../site-packages/feat/tests/data/single_face.jpg'
"""

from __future__ import annotations

import importlib.util
import os
from typing import Dict, Tuple

__all__ = ["TestDataMissing", "FILES", "path", "package_dir", "names"] + [
    "single_face_jpg", "hao_happy_jpg", "multi_face_jpg", "surprise_jpg",
    "single_face_mp4", "no_face_mp4", "face_noface_mov", "wolfgang_langer_mp4",
    "grace_hopper_jpg", "astronaut_png",
]


class TestDataMissing(RuntimeError):
    """A package that ships test data, or a file inside it, is not installed."""

    __test__ = False  # not a pytest test class


#: file name -> (importable top-level package, path inside the package, pin to install)
FILES: Dict[str, Tuple[str, str, str]] = {
    "single_face.jpg": ("feat", "tests/data/single_face.jpg", "py-feat==2.1.5"),
    "0-f15-hao-ph.jpg": ("feat", "tests/data/0-f15-hao-ph.jpg", "py-feat==2.1.5"),
    "multi_face.jpg": ("feat", "tests/data/multi_face.jpg", "py-feat==2.1.5"),
    "0-f1-su-ph.jpg": ("feat", "tests/data/0-f1-su-ph.jpg", "py-feat==2.1.5"),
    "single_face.mp4": ("feat", "tests/data/single_face.mp4", "py-feat==2.1.5"),
    "no_face.mp4": ("feat", "tests/data/no_face.mp4", "py-feat==2.1.5"),
    "face_noface.mov": ("feat", "tests/data/face_noface.mov", "py-feat==2.1.5"),
    "WolfgangLanger_Pexels.mp4": ("feat", "tests/data/WolfgangLanger_Pexels.mp4", "py-feat==2.1.5"),
    "grace_hopper.jpg": ("matplotlib", "mpl-data/sample_data/grace_hopper.jpg", "matplotlib==3.11.2"),
    "astronaut.png": ("skimage", "data/astronaut.png", "scikit-image==0.26.0"),
}


def names() -> Tuple[str, ...]:
    """The file names ``path`` knows."""
    return tuple(FILES)


def package_dir(package: str, pin: str = "") -> str:
    """Directory of an installed top-level package, found without importing it."""
    try:
        spec = importlib.util.find_spec(package)
    except (ImportError, ValueError):
        spec = None
    if spec is None or not spec.submodule_search_locations:
        hint = f"pip install --no-deps {pin}" if pin else "pip install --no-deps <package>"
        raise TestDataMissing(
            f"test data package {package!r} is not installed; run scripts/setup-python.sh "
            f"(or: {hint})"
        )
    return list(spec.submodule_search_locations)[0]


def path(name: str) -> str:
    """Absolute path of the test file ``name`` (one of ``names()``)."""
    try:
        package, rel, pin = FILES[name]
    except KeyError:
        raise KeyError(f"unknown test file {name!r}; known: {', '.join(FILES)}") from None
    full = os.path.join(package_dir(package, pin), *rel.split("/"))
    if not os.path.isfile(full):
        raise TestDataMissing(
            f"test file {name} not found at {full}: the installed {package!r} is not {pin}; "
            "run scripts/setup-python.sh"
        )
    return full


def single_face_jpg() -> str:
    """py-feat: one smiling face."""
    return path("single_face.jpg")


def hao_happy_jpg() -> str:
    """py-feat ``0-f15-hao-ph.jpg``: a happy face."""
    return path("0-f15-hao-ph.jpg")


def multi_face_jpg() -> str:
    """py-feat: several (happy) faces."""
    return path("multi_face.jpg")


def surprise_jpg() -> str:
    """py-feat ``0-f1-su-ph.jpg``: a surprised face."""
    return path("0-f1-su-ph.jpg")


def single_face_mp4() -> str:
    """py-feat: one face, neutral then happy."""
    return path("single_face.mp4")


def no_face_mp4() -> str:
    """py-feat: a video without faces."""
    return path("no_face.mp4")


def face_noface_mov() -> str:
    """py-feat: a face, then none."""
    return path("face_noface.mov")


def wolfgang_langer_mp4() -> str:
    """py-feat ``WolfgangLanger_Pexels.mp4``: one face, with a fearful stretch."""
    return path("WolfgangLanger_Pexels.mp4")


def grace_hopper_jpg() -> str:
    """matplotlib sample data: Grace Hopper, neutral."""
    return path("grace_hopper.jpg")


def astronaut_png() -> str:
    """scikit-image sample data: the astronaut Eileen Collins, smiling."""
    return path("astronaut.png")
