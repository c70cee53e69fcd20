"""Tests of the face-set builder (affectrl_face.faceset) and of the batch reader of
the ``faces:DIR`` source (affectrl_face.faces), on the real images of the pinned
test-data packages. Run: .venv/bin/python -m pytest affect-proc/python/tests -q
"""

import hashlib
import json
import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from affectrl_face import EXPRESSIONS, faceset  # noqa: E402
from affectrl_face.faces import ImageError, classify_files  # noqa: E402


def digest(folder):
    h = hashlib.sha256()
    for cls in faceset.CLASSES:
        for name in sorted(os.listdir(os.path.join(folder, cls))):
            h.update(name.encode())
            with open(os.path.join(folder, cls, name), "rb") as f:
                h.update(f.read())
    return h.hexdigest()


def files(folder, cls):
    d = os.path.join(folder, cls)
    return [os.path.join(d, n) for n in sorted(os.listdir(d))]


def reads(folder, cls):
    rows, _ = classify_files(files(folder, cls))
    return ["noface" if not face else EXPRESSIONS[max(range(7), key=v.__getitem__)] for face, v in rows]


def test_same_seed_same_set_other_seed_other_set(tmp_path):
    a = faceset.build(str(tmp_path / "a"), difficulty=0.6, per_class=4, seed=3)
    b = faceset.build(str(tmp_path / "b"), difficulty=0.6, per_class=4, seed=3)
    c = faceset.build(str(tmp_path / "c"), difficulty=0.6, per_class=4, seed=4)
    assert digest(tmp_path / "a") == digest(tmp_path / "b")
    assert digest(tmp_path / "a") != digest(tmp_path / "c")
    assert a["files"] == b["files"] != c["files"]
    m = json.loads((tmp_path / "a" / "manifest.json").read_text())
    assert (m["seed"], m["difficulty"], m["per_class"]) == (3, 0.6, 4)
    assert [f["file"] for f in m["files"]][:2] == ["happy/happy-000.jpg", "happy/happy-001.jpg"]
    for cls in faceset.CLASSES:
        assert len(files(tmp_path / "a", cls)) == 4


def test_difficulty_zero_is_read_as_intended_and_full_difficulty_is_not(tmp_path):
    faceset.build(str(tmp_path / "easy"), difficulty=0.0, per_class=6, seed=1)
    faceset.build(str(tmp_path / "hard"), difficulty=1.0, per_class=6, seed=1)
    for cls in faceset.CLASSES:
        assert reads(tmp_path / "easy", cls) == [cls] * 6, cls
    hard = [r for cls in faceset.CLASSES for r in reads(tmp_path / "hard", cls)]
    right = sum(r == cls for cls, r in zip([c for c in faceset.CLASSES for _ in range(6)], hard))
    assert right <= len(hard) // 2, hard


def test_augmentations_grow_with_difficulty_only(tmp_path):
    low = faceset.build(str(tmp_path / "low"), difficulty=0.2, per_class=3, seed=5)["files"]
    high = faceset.build(str(tmp_path / "high"), difficulty=0.8, per_class=3, seed=5)["files"]
    for lo, hi in zip(low, high):
        assert lo["flip"] == hi["flip"] and lo["base"] == hi["base"]
        assert abs(hi["rotation_deg"]) == pytest.approx(4 * abs(lo["rotation_deg"]), rel=1e-3, abs=1e-3)
        assert hi["blur_sigma"] >= lo["blur_sigma"]
        assert hi["jpeg_quality"] <= lo["jpeg_quality"]


def test_bad_arguments_and_a_used_folder_are_refused(tmp_path):
    with pytest.raises(ValueError, match="difficulty"):
        faceset.build(str(tmp_path / "x"), difficulty=1.5)
    with pytest.raises(ValueError, match="per_class"):
        faceset.build(str(tmp_path / "x"), difficulty=0.5, per_class=0)
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "f").write_text("x")
    with pytest.raises(FileExistsError, match="not empty"):
        faceset.build(str(tmp_path / "used"), difficulty=0.5)


def test_classify_files_names_an_unreadable_image(tmp_path):
    bad = tmp_path / "broken.jpg"
    bad.write_bytes(b"not an image")
    with pytest.raises(ImageError, match="broken.jpg"):
        classify_files([str(bad)])
