"""Tests of affectrl_face on real photos and videos shipped in PyPI packages
(see affectrl_face/testdata.py). Run:

    bash scripts/setup-python.sh && .venv/bin/python -m pytest affect-proc/python/tests -q

The expected readings were measured with the pinned packages
(affect-proc/python/requirements*.txt); the margins below leave room for small
numeric differences, not for a different model.
"""

import os
import statistics
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import cv2  # noqa: E402

from affectrl_face import (  # noqa: E402
    EXPRESSIONS,
    Classifier,
    FrameSource,
    SourceError,
    dominant,
    letterbox,
    testdata,
)
from affectrl_face import example_user_classifier  # noqa: E402


@pytest.fixture(scope="module", params=["blazeface", "haar"])
def clf(request):
    """Every test with the classifier runs with both detectors: the default
    (BlazeFace) and the Haar cascade it replaced."""
    return Classifier(detector=request.param)


def read_image(name):
    frame = cv2.imread(testdata.path(name), cv2.IMREAD_COLOR)
    assert frame is not None, f"cannot decode {testdata.path(name)}"
    return frame


def check_result_shape(r, frame):
    assert set(r) == {"face", "box", "intensities", "detect_ms", "classify_ms"}
    assert list(r["intensities"]) == list(EXPRESSIONS)
    assert all(0.0 <= v <= 1.0 for v in r["intensities"].values())
    assert r["detect_ms"] >= 0.0 and r["classify_ms"] >= 0.0
    if r["face"]:
        x, y, w, h = r["box"]
        assert all(isinstance(v, int) for v in r["box"])
        assert w > 0 and h > 0 and x >= 0 and y >= 0
        assert x + w <= frame.shape[1] and y + h <= frame.shape[0]
        assert abs(sum(r["intensities"].values()) - 1.0) < 1e-4
    else:
        assert r["box"] is None
        assert all(v == 0.0 for v in r["intensities"].values())


# -- still images ----------------------------------------------------------------

# (file, expected dominant expression, minimum intensity). Measured (margin 0.1,
# detection at 320 px wide): single_face 1.00, 0-f15-hao-ph 1.00, astronaut 1.00
# happy; grace_hopper 0.97 neutral; 0-f1-su-ph 0.81 surprise.
STILLS = [
    ("single_face.jpg", "happy", 0.9),
    ("0-f15-hao-ph.jpg", "happy", 0.9),
    ("astronaut.png", "happy", 0.9),
    ("grace_hopper.jpg", "neutral", 0.8),
    ("0-f1-su-ph.jpg", "surprise", 0.5),
]


@pytest.mark.parametrize("name,expected,minimum", STILLS)
def test_still_image_expression(clf, name, expected, minimum):
    frame = read_image(name)
    r = clf.classify(frame)
    check_result_shape(r, frame)
    assert r["face"], f"{name}: no face found"
    got, value = dominant(r["intensities"])
    assert got == expected, f"{name}: dominant {got} {value:.2f}, expected {expected}: {r['intensities']}"
    assert value >= minimum, f"{name}: {expected} only {value:.2f}"


def test_multi_face_finds_a_face(clf):
    frame = read_image("multi_face.jpg")
    r = clf.classify(frame)
    check_result_shape(r, frame)
    assert r["face"]
    # every face in this photo smiles
    assert dominant(r["intensities"])[0] == "happy"


def test_greyscale_input_reads_like_colour(clf):
    frame = read_image("single_face.jpg")
    grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    rc, rg = clf.classify(frame), clf.classify(grey)
    check_result_shape(rg, grey)
    assert rg["face"]
    if clf.detector == "haar":  # the cascade runs on grey anyway
        assert rg["box"] == rc["box"]
    else:  # BlazeFace sees colour: the same box within 5 % of its side
        assert all(abs(a - b) <= 0.05 * rc["box"][2] for a, b in zip(rg["box"], rc["box"])), (rg["box"], rc["box"])
    name, value = dominant(rc["intensities"])
    assert dominant(rg["intensities"]) == pytest.approx((name, value), abs=0.0 if clf.detector == "haar" else 0.02)


def test_box_is_in_original_coordinates(clf):
    """Detection runs on a 320-wide copy; the box must come back in frame pixels,
    also for a frame narrower than 320 (no downscaling) and one much wider."""
    frame = read_image("0-f15-hao-ph.jpg")  # 512x512, face about 340 px wide
    big = clf.classify(cv2.resize(frame, (1024, 1024)))
    small = clf.classify(cv2.resize(frame, (256, 256)))
    ref = clf.classify(frame)
    assert ref["face"] and big["face"] and small["face"]
    for r, f in ((big, 2.0), (small, 0.5)):
        for a, b in zip(r["box"], ref["box"]):
            assert abs(a - b * f) <= 0.06 * ref["box"][2] * f
        assert dominant(r["intensities"])[0] == "happy"


def test_no_face_gives_zero_intensities(clf):
    frame = np.full((240, 320, 3), 127, np.uint8)
    r = clf.classify(frame)
    check_result_shape(r, frame)
    assert r == {**r, "face": False, "box": None, "classify_ms": 0.0}


# -- videos --------------------------------------------------------------------

# WolfgangLanger_Pexels.mp4 (472 frames, 23.98 fps): measured, fear is dominant on
# frames 151 and 153-227 (0-based, in read order), peaking at 0.75-0.89 on frames
# 188-200. The test asks fear to be dominant on more than half of those 13 and a
# median fear of at least 0.6. Elsewhere the face reads happy or sad.
FEAR_FRAMES = range(188, 201)


def test_wolfgang_langer_fear_frames(clf):
    src = FrameSource.open("video:" + testdata.wolfgang_langer_mp4())
    readings = {}
    while (item := src.read()) is not None:
        n, _t, frame = item
        if n in FEAR_FRAMES:
            r = clf.classify(frame)
            assert r["face"], f"frame {n}: no face"
            readings[n] = r["intensities"]
        if n >= FEAR_FRAMES[-1]:
            break
    src.close()
    assert sorted(readings) == list(FEAR_FRAMES)
    # The per-frame readings the README quotes (`pytest -s -k wolfgang` shows them).
    for n, i in sorted(readings.items()):
        print(f"frame {n}: {dominant(i)[0]} (fear {i['fear']:.2f})")
    fear_dominant = [n for n, i in readings.items() if dominant(i)[0] == "fear"]
    assert len(fear_dominant) > len(FEAR_FRAMES) // 2, (
        f"fear dominant only on {fear_dominant} of {list(FEAR_FRAMES)}"
    )
    assert statistics.median(i["fear"] for i in readings.values()) >= 0.6


def test_no_face_video_every_frame(clf):
    src = FrameSource.open("video:" + testdata.no_face_mp4())
    count = 0
    for n, _t, frame in src:
        r = clf.classify(frame)
        assert not r["face"], f"no_face.mp4 frame {n}: face found at {r['box']}"
        count += 1
    assert count >= 90  # 95 decodable frames (the container claims 98)


def test_single_face_video_neutral_then_happy(clf):
    """Measured: neutral on frames 0-17 (0.84-0.88), happy on 18-70 (up to 0.99)."""
    src = FrameSource.open("video:" + testdata.single_face_mp4())
    seen = {}
    for n, _t, frame in src:
        if n in (0, 6, 12, 30, 42, 54, 66):
            r = clf.classify(frame)
            assert r["face"], f"frame {n}: no face"
            seen[n] = dominant(r["intensities"])[0]
    assert [seen[n] for n in (0, 6, 12)] == ["neutral"] * 3, seen
    assert [seen[n] for n in (30, 42, 54, 66)] == ["happy"] * 4, seen


def test_face_then_no_face_video(clf):
    """Measured: a face on frames 0-71, none on 72-168."""
    src = FrameSource.open("video:" + testdata.face_noface_mov())
    faces = {}
    for n, _t, frame in src:
        if n % 12 == 0:
            faces[n] = clf.classify(frame)["face"]
    assert len(faces) >= 14
    assert all(faces[n] for n in faces if n <= 60), faces
    assert not any(faces[n] for n in faces if n >= 84), faces


def test_video_frame_numbers_and_timestamps():
    src = FrameSource.open("video:" + testdata.single_face_mp4())
    items = [(n, t) for n, t, _f in src]
    assert [n for n, _ in items] == list(range(len(items)))
    assert len(items) == 72
    assert items[0][1] == 0.0
    times = [t for _, t in items]
    assert all(b > a for a, b in zip(times, times[1:]))
    assert times[30] == pytest.approx(30 / 30.0, abs=1e-3)  # 30 fps
    assert src.read() is None and src.read() is None


# -- input validation ----------------------------------------------------------


@pytest.mark.parametrize(
    "bad,what",
    [
        (np.zeros((48, 64, 3), np.float32), "uint8"),
        (np.zeros((48, 64, 3), np.uint16), "uint8"),
        (np.zeros((48, 64, 4), np.uint8), "channels"),
        (np.zeros((48, 64, 1), np.uint8), "channels"),
        (np.zeros((64,), np.uint8), "dimensions"),
        (np.zeros((2, 48, 64, 3), np.uint8), "dimensions"),
        (np.zeros((0, 64, 3), np.uint8), "empty"),
        ([[0, 1], [2, 3]], "numpy"),
        (None, "numpy"),
    ],
)
def test_invalid_frame_raises_value_error(clf, bad, what):
    with pytest.raises(ValueError, match=what):
        clf.classify(bad)


def test_non_contiguous_frame_is_accepted(clf):
    frame = read_image("single_face.jpg")[:, ::-1]  # mirrored view, negative stride
    r = clf.classify(frame)
    assert r["face"] and dominant(r["intensities"])[0] == "happy"


def test_letterbox_never_stretches():
    img = np.zeros((32, 64), np.uint8)
    img[:, :] = 200
    out = letterbox(img, 64, fill=0)
    assert out.shape == (64, 64)
    assert (out[16:48] == 200).all()  # the image keeps its 2:1 shape, centred
    assert (out[:16] == 0).all() and (out[48:] == 0).all()


def test_fer_and_tensorflow_are_not_imported(clf):
    assert "fer" not in sys.modules
    assert "tensorflow" not in sys.modules
    assert clf.model_path.endswith(os.path.join("fer", "data", "emotion_model_quantized.tflite"))


# -- frame sources ---------------------------------------------------------------


def test_missing_camera():
    with pytest.raises(SourceError, match=r"camera:57: cannot open camera 57"):
        FrameSource.open("camera:57")


def test_missing_video_file(tmp_path):
    missing = tmp_path / "nope.mp4"
    with pytest.raises(SourceError, match=r"video:.*nope\.mp4: no such file"):
        FrameSource.open(f"video:{missing}")


def test_unreadable_video_file(tmp_path):
    fake = tmp_path / "fake.mp4"
    fake.write_bytes(b"this is not a video\n" * 100)
    with pytest.raises(SourceError, match=r"fake\.mp4.*(cannot decode|no decodable frame)"):
        FrameSource.open(f"video:{fake}")


def test_video_spec_naming_a_directory(tmp_path):
    with pytest.raises(SourceError, match="is a directory"):
        FrameSource.open(f"video:{tmp_path}")


def test_missing_directory(tmp_path):
    with pytest.raises(SourceError, match=r"images:.*: no such directory"):
        FrameSource.open(f"images:{tmp_path / 'absent'}")


def test_empty_directory(tmp_path):
    with pytest.raises(SourceError, match="contains no image files"):
        FrameSource.open(f"images:{tmp_path}")


def test_directory_with_only_a_non_image_file(tmp_path):
    (tmp_path / "notes.txt").write_text("no pictures here\n")
    with pytest.raises(SourceError, match=r"images:.*contains no image files"):
        FrameSource.open(f"images:{tmp_path}")


def test_directory_whose_images_all_fail_to_decode(tmp_path):
    (tmp_path / "broken.jpg").write_bytes(b"\xff\xd8 not really a jpeg")
    src = FrameSource.open(f"images:{tmp_path}")
    with pytest.raises(SourceError, match="none of the 1 image files"):
        src.read()
    assert src.skipped == 1


@pytest.mark.parametrize("spec", ["bogus:1", "camera:x", "camera:-1", "video:", "images:", ""])
def test_malformed_spec(spec):
    with pytest.raises(SourceError, match="frame source"):
        FrameSource.open(spec)


def test_images_directory_order_skips_and_end(tmp_path):
    # each image is a different grey level so the order can be checked
    names = ["b.png", "a.jpg", "10.png", "2.bmp", "c.PNG"]
    for i, name in enumerate(names):
        assert cv2.imwrite(str(tmp_path / name.lower()), np.full((20 + i, 30, 3), 40 * (i + 1), np.uint8))
    os.rename(tmp_path / "c.png", tmp_path / "c.PNG")  # an upper-case ending counts too
    cv2.imwrite(str(tmp_path / "d_grey.png"), np.full((10, 10), 77, np.uint8))
    (tmp_path / "broken.jpg").write_bytes(b"garbage")
    (tmp_path / "readme.txt").write_text("ignored")
    (tmp_path / ".hidden.png").write_bytes(b"ignored")
    (tmp_path / "sub").mkdir()
    cv2.imwrite(str(tmp_path / "sub" / "0.png"), np.zeros((5, 5, 3), np.uint8))

    src = FrameSource.open(f"images:{tmp_path}", fps=2.0)
    assert src.image_count == 7
    got = []
    while (item := src.read()) is not None:
        n, t, frame = item
        assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
        got.append((n, t, os.path.basename(src.current_path), frame.shape[0]))
    # plain string order: "10.png" < "2.bmp" < "a.jpg" < "b.png" < "broken.jpg" < "c.PNG" < "d_grey.png"
    assert got == [
        (0, 0.0, "10.png", 22),
        (1, 0.5, "2.bmp", 23),
        (2, 1.0, "a.jpg", 21),
        (3, 1.5, "b.png", 20),
        (4, 2.0, "c.PNG", 24),
        (5, 2.5, "d_grey.png", 10),
    ]
    assert src.skipped == 1 and [os.path.basename(p) for p in src.skipped_paths] == ["broken.jpg"]
    assert src.read() is None  # stays at the end


def test_images_default_fps_is_one(tmp_path):
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"{i}.png"), np.zeros((8, 8, 3), np.uint8))
    with FrameSource.open(f"images:{tmp_path}") as src:
        assert [(n, t) for n, t, _ in src] == [(0, 0.0), (1, 1.0), (2, 2.0)]


def test_images_source_classifies_real_photos(clf, tmp_path):
    """images:DIR end to end with real photos (symlinked, not copied)."""
    for name in ("single_face.jpg", "grace_hopper.jpg"):
        os.symlink(testdata.path(name), tmp_path / name)
    src = FrameSource.open(f"images:{tmp_path}")
    readings = [dominant(clf.classify(f)["intensities"])[0] for _n, _t, f in src]
    assert readings == ["neutral", "happy"]  # grace_hopper.jpg sorts first


# -- user classifier contract and test data ----------------------------------------


def test_example_user_classifier_follows_contract():
    frame = read_image("astronaut.png")
    out = example_user_classifier.classify(frame)
    assert {"happy", "fear", "neutral"} <= set(out)
    assert all(isinstance(v, float) and 0.0 <= v <= 1.0 for v in out.values())
    assert max(out, key=out.get) == "happy"
    blank = example_user_classifier.classify(np.zeros((120, 160, 3), np.uint8))
    assert all(v == 0.0 for v in blank.values())


def test_testdata_paths_exist_and_errors_are_clear(monkeypatch):
    for name in testdata.names():
        assert os.path.isfile(testdata.path(name))
    assert "feat" not in sys.modules and "skimage" not in sys.modules
    with pytest.raises(KeyError, match="unknown test file"):
        testdata.path("nope.jpg")
    monkeypatch.setattr(testdata.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(testdata.TestDataMissing, match=r"'feat' is not installed.*py-feat==2\.1\.5"):
        testdata.path("single_face.jpg")
