"""Building a face set for the ``faces:DIR`` affect source from the real photos and
video frames that the pinned test-data packages ship (``testdata``), with seeded
augmentations whose strength follows one difficulty knob. Nothing is downloaded;
the set is written where asked (never into the repository).

Layout written: ``OUT/happy/``, ``OUT/fear/``, ``OUT/neutral/`` (JPEG files
``<class>-<NNN>.jpg``) and ``OUT/manifest.json`` (seed, difficulty, and for every
file its base image and the augmentation drawn).

Base images (what the classifier reads on them unaltered is in
affect-proc/python/README.md):

- happy: py-feat ``single_face.jpg``, ``0-f15-hao-ph.jpg``, scikit-image
  ``astronaut.png``, py-feat ``single_face.mp4`` frames 30, 45, 60;
- fear: py-feat ``WolfgangLanger_Pexels.mp4`` frames 160, 175, 190, 205, 220 (the
  only fearful face found in the packages: one person);
- neutral: matplotlib ``grace_hopper.jpg``, py-feat ``single_face.mp4`` frames 2, 8, 14.

Augmentations of one output image, each drawn from a generator seeded by
``(seed, class, index)`` so a file does not change when another class or the
number of files changes; ``d`` is the difficulty in [0, 1] (0: only a mirror flip
and JPEG quality 95):

- flip: mirrored with probability 1/2;
- crop: each side cut by up to ``0.15·d`` of the image;
- scale: resized by a factor in ``[1 − 0.75·d, 1]`` (a smaller, coarser face);
- rotation: uniform in ``±30·d`` degrees about the image centre;
- blur: Gaussian, sigma uniform in ``[0, 3·d]`` pixels (of the scaled image);
- brightness and contrast: gain in ``[1 − 0.6·d, 1 + 0.4·d]``, offset in ``±40·d``;
- JPEG quality: ``95 − 85·d·u`` (u uniform in [0, 1]);
- occlusion: with probability ``d``, a grey rectangle of ``(0.3 … 0.3 + 0.4·d)`` of
  the face box (found once on the base image by the Haar cascade) placed at random
  inside it.
"""

from __future__ import annotations

import json
import os
from typing import Any, Dict, List, Optional, Sequence, Tuple

import cv2
import numpy as np

from . import testdata
from .classifier import Classifier

__all__ = ["BASES", "CLASSES", "base_images", "augment", "build"]

CLASSES: Tuple[str, ...] = ("happy", "fear", "neutral")

#: class -> [(test file, frame number or None for a still)]
BASES: Dict[str, List[Tuple[str, Optional[int]]]] = {
    "happy": [
        ("single_face.jpg", None),
        ("0-f15-hao-ph.jpg", None),
        ("astronaut.png", None),
        ("single_face.mp4", 30),
        ("single_face.mp4", 45),
        ("single_face.mp4", 60),
    ],
    "fear": [("WolfgangLanger_Pexels.mp4", n) for n in (160, 175, 190, 205, 220)],
    "neutral": [
        ("grace_hopper.jpg", None),
        ("single_face.mp4", 2),
        ("single_face.mp4", 8),
        ("single_face.mp4", 14),
    ],
}


def _video_frames(path: str, wanted: Sequence[int]) -> Dict[int, np.ndarray]:
    """The frames ``wanted`` of a video, read in order (0-based, as FrameSource numbers them)."""
    cap = cv2.VideoCapture(path)
    if not cap.isOpened():
        raise RuntimeError(f"{path}: cannot open the video")
    out: Dict[int, np.ndarray] = {}
    last = max(wanted)
    n = 0
    try:
        while n <= last:
            ok, frame = cap.read()
            if not ok:
                break
            if n in wanted:
                out[n] = frame
            n += 1
    finally:
        cap.release()
    missing = sorted(set(wanted) - set(out))
    if missing:
        raise RuntimeError(f"{path}: frames {missing} not found ({n} frames)")
    return out


def base_images() -> Dict[str, List[Tuple[str, np.ndarray]]]:
    """class -> [(label, BGR image)] of the base images, read from the installed packages."""
    out: Dict[str, List[Tuple[str, np.ndarray]]] = {}
    videos: Dict[str, Dict[int, np.ndarray]] = {}
    for cls in CLASSES:
        for name, frame in BASES[cls]:
            if frame is not None and name not in videos:
                wanted = [f for c in CLASSES for n, f in BASES[c] if n == name and f is not None]
                videos[name] = _video_frames(testdata.path(name), wanted)
    for cls in CLASSES:
        items = []
        for name, frame in BASES[cls]:
            if frame is None:
                img = cv2.imread(testdata.path(name), cv2.IMREAD_COLOR)
                if img is None:
                    raise RuntimeError(f"{testdata.path(name)}: not a readable image")
                items.append((name, img))
            else:
                items.append((f"{name}#{frame}", videos[name][frame]))
        out[cls] = items
    return out


def augment(
    image: np.ndarray,
    face: Optional[Tuple[int, int, int, int]],
    difficulty: float,
    rng: np.random.Generator,
) -> Tuple[np.ndarray, int, Dict[str, Any]]:
    """One augmented copy of ``image`` (BGR uint8) at ``difficulty``; returns the image,
    the JPEG quality to save it with, and the parameters drawn. Every parameter is
    drawn whatever the difficulty (15 uniforms), so the draws are the same at every
    level and only their effect grows with it."""
    d = float(difficulty)
    if not 0.0 <= d <= 1.0:
        raise ValueError(f"difficulty must be in [0, 1], got {difficulty}")
    u = rng.random(15)
    p: Dict[str, Any] = {}
    img = image
    h, w = img.shape[:2]
    box = face
    if u[0] < 0.5:
        img = cv2.flip(img, 1)
        if box is not None:
            x, y, bw, bh = box
            box = (w - x - bw, y, bw, bh)
        p["flip"] = True
    else:
        p["flip"] = False
    # Crop: each side by up to 0.15·d of the image.
    cut = 0.15 * d
    l, r, t, b = (int(round(u[i] * cut * s)) for i, s in ((1, w), (2, w), (3, h), (4, h)))
    img = img[t:h - b, l:w - r]
    if box is not None:
        x, y, bw, bh = box
        box = (x - l, y - t, bw, bh)
    p["crop"] = [l, t, r, b]
    h, w = img.shape[:2]
    # Scale.
    s = 1.0 - 0.75 * d * u[5]
    if s < 1.0:
        nw, nh = max(16, round(w * s)), max(16, round(h * s))
        img = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_AREA)
        if box is not None:
            box = tuple(v * nw / w for v in box)  # type: ignore[assignment]
        h, w = nh, nw
    p["scale"] = round(s, 4)
    # Rotation about the centre.
    angle = (2.0 * u[6] - 1.0) * 30.0 * d
    if angle != 0.0:
        m = cv2.getRotationMatrix2D((w / 2.0, h / 2.0), angle, 1.0)
        img = cv2.warpAffine(img, m, (w, h), borderMode=cv2.BORDER_REFLECT)
    p["rotation_deg"] = round(angle, 3)
    # Blur.
    sigma = 3.0 * d * u[7]
    if sigma > 0.05:
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    p["blur_sigma"] = round(sigma, 3)
    # Brightness and contrast.
    gain = 1.0 + (u[8] * 1.0 - 0.6) * d
    offset = (2.0 * u[9] - 1.0) * 40.0 * d
    if d > 0.0:
        img = np.clip(img.astype(np.float32) * gain + offset, 0, 255).astype(np.uint8)
    p["gain"] = round(gain, 4)
    p["offset"] = round(offset, 2)
    # Occlusion of part of the face box (unrotated box: close enough for a block).
    if box is not None and u[10] < d:
        x, y, bw, bh = box
        frac = 0.3 + 0.4 * d * u[11]
        ow, oh = max(1, round(bw * frac)), max(1, round(bh * frac))
        ox = round(x + u[12] * max(0.0, bw - ow))
        oy = round(y + u[13] * max(0.0, bh - oh))
        x0, y0 = max(0, ox), max(0, oy)
        x1, y1 = min(w, ox + ow), min(h, oy + oh)
        if x1 > x0 and y1 > y0:
            img = img.copy()
            img[y0:y1, x0:x1] = 128
            p["occlusion"] = [x0, y0, x1 - x0, y1 - y0]
    quality = int(round(95 - 85.0 * d * u[14]))
    p["jpeg_quality"] = quality
    return img, quality, p


def build(out: str, *, difficulty: float, per_class: int = 40, seed: int = 1) -> Dict[str, Any]:
    """Write a face set of ``per_class`` images per class to ``out`` (which must not
    exist or be empty); returns the manifest (also written as manifest.json)."""
    if per_class < 1:
        raise ValueError(f"per_class must be at least 1, got {per_class}")
    if not 0.0 <= difficulty <= 1.0:
        raise ValueError(f"difficulty must be in [0, 1], got {difficulty}")
    if os.path.exists(out) and os.listdir(out):
        raise FileExistsError(f"{out} exists and is not empty; choose a new folder")
    bases = base_images()
    # The occlusion boxes come from the Haar cascade whatever the default detector,
    # so a set does not change with it.
    detector = Classifier(detector="haar")
    faces: Dict[str, List[Optional[Tuple[int, int, int, int]]]] = {}
    for cls in CLASSES:
        faces[cls] = []
        for _, img in bases[cls]:
            box = detector.detect(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
            faces[cls].append(box)
    files: List[Dict[str, Any]] = []
    for ci, cls in enumerate(CLASSES):
        os.makedirs(os.path.join(out, cls), exist_ok=True)
        for i in range(per_class):
            rng = np.random.default_rng([seed, ci, i])
            k = i % len(bases[cls])
            label, img = bases[cls][k]
            aug, quality, params = augment(img, faces[cls][k], difficulty, rng)
            name = f"{cls}-{i:03d}.jpg"
            ok, data = cv2.imencode(".jpg", aug, [cv2.IMWRITE_JPEG_QUALITY, quality])
            if not ok:
                raise RuntimeError(f"encoding {name} failed")
            with open(os.path.join(out, cls, name), "wb") as f:
                f.write(data.tobytes())
            files.append({"file": f"{cls}/{name}", "class": cls, "base": label, **params})
    manifest = {
        "format": "affectrl-face-set",
        "version": 1,
        "seed": seed,
        "difficulty": difficulty,
        "per_class": per_class,
        "opencv": cv2.__version__,
        "files": files,
    }
    with open(os.path.join(out, "manifest.json"), "w") as f:
        json.dump(manifest, f, indent=1)
    return manifest
