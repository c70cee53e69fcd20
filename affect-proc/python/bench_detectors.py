#!/usr/bin/env python3
"""The face detectors side by side, on the same frames and images.

    .venv/bin/python affect-proc/python/bench_detectors.py [--frames 200]
        [--levels 0 0.2 0.4 0.6 0.8 1] [--per-class 40] [--seed 1] [--sets DIR]
        [--detectors blazeface,blazeface-full,haar]

1. Latency: the first ``--frames`` frames of py-feat's WolfgangLanger_Pexels.mp4
   (640x360) letterboxed to 640x480 (black bars above and below, the face unscaled),
   decoded once and held in memory, each classified by ``Classifier.classify`` with
   one LiteRT thread and OpenCV on one thread: frame → affect sample (the whole call:
   grey conversion, detection, crop, model) p50/p99 in wall time and in the
   thread's CPU time (``time.thread_time``, less moved by other processes on a busy
   machine), detection and classification p50, frames/s, and on how many frames a
   face was found. Run it on one core with
   ``taskset -c 0``.
2. Accuracy per difficulty level: a face set per level built by make_face_set's
   ``faceset.build`` (in a temporary folder, or ``--sets DIR/dD`` kept and reused),
   every image read by each detector: the images on which a face was found, per class
   and all, and the expression accuracy as the agent sees it (the dominant
   intensity; no face counts as neutral, so a neutral image with no face found is
   read right, as ``faces.md`` counts it).

Prints markdown tables. Measures, asserts nothing.
"""

import argparse
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from affectrl_face import DETECTORS, Classifier, faceset, testdata  # noqa: E402

FRAME_W, FRAME_H = 640, 480


def frames_640x480(n):
    cap = cv2.VideoCapture(testdata.wolfgang_langer_mp4())
    out = []
    try:
        while len(out) < n:
            ok, f = cap.read()
            if not ok:
                break
            h, w = f.shape[:2]
            if w != FRAME_W or h > FRAME_H:
                f = cv2.resize(f, (FRAME_W, round(h * FRAME_W / w)), interpolation=cv2.INTER_AREA)
                h = f.shape[0]
            top = (FRAME_H - h) // 2
            f = cv2.copyMakeBorder(f, top, FRAME_H - h - top, 0, 0, cv2.BORDER_CONSTANT, value=(0, 0, 0))
            out.append(np.ascontiguousarray(f))
    finally:
        cap.release()
    return out


def dominant_as_agent(r):
    """The agent's reading: the unique largest intensity, else neutral; no face is neutral."""
    if not r["face"]:
        return "neutral"
    items = sorted(r["intensities"].items(), key=lambda kv: -kv[1])
    if items[0][1] <= 0.0 or (len(items) > 1 and items[1][1] == items[0][1]):
        return "neutral"
    return items[0][0]


#: extra Classifier arguments for the BlazeFace detectors (--box-scale, --box-shift, --min-score)
BLAZE_KWARGS = {}


def make(name):
    return Classifier(detector=name, num_threads=1, **(BLAZE_KWARGS if name.startswith("blazeface") else {}))


def latency(detectors, frames, warmup=5):
    print(f"## Latency: {len(frames)} frames {FRAME_W}x{FRAME_H} (WolfgangLanger_Pexels.mp4 letterboxed), "
          f"{warmup} warm-up, one LiteRT thread\n")
    print("| detector | frame → sample p50 | p99 | CPU p50 | CPU p99 | detect p50 | classify p50 | frames/s | face found |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name in detectors:
        clf = make(name)
        for f in frames[:warmup]:
            clf.classify(f)
        total, cpu, detect, classify = [], [], [], []
        faces = 0
        started = time.perf_counter()
        for f in frames:
            c0 = time.thread_time()
            t0 = time.perf_counter()
            r = clf.classify(f)
            total.append((time.perf_counter() - t0) * 1e3)
            cpu.append((time.thread_time() - c0) * 1e3)
            detect.append(r["detect_ms"])
            if r["face"]:
                faces += 1
                classify.append(r["classify_ms"])
        wall = time.perf_counter() - started
        p = lambda v, q: np.percentile(v, q) if v else float("nan")  # noqa: E731
        print(f"| {name} | {p(total, 50):.2f} ms | {p(total, 99):.2f} ms | {p(cpu, 50):.2f} ms | {p(cpu, 99):.2f} ms | {p(detect, 50):.2f} ms | "
              f"{p(classify, 50):.2f} ms | {len(frames) / wall:.1f} | {faces}/{len(frames)} |")
    print()


def accuracy(detectors, levels, per_class, seed, sets):
    print(f"## Accuracy: face sets of {per_class} images a class (seed {seed}), per difficulty\n")
    classes = faceset.CLASSES
    head = " | ".join(f"face {c}" for c in classes)
    print(f"| d | detector | {head} | face all | expression {' | expression '.join(classes)} | expression all |")
    print("|---|---|" + "---:|" * (2 * len(classes) + 2))
    clfs = {name: make(name) for name in detectors}
    with tempfile.TemporaryDirectory(prefix="affectrl-detectors-") as tmp:
        for d in levels:
            out = os.path.join(sets or tmp, f"d{d:g}")
            if not os.path.isfile(os.path.join(out, "manifest.json")):
                faceset.build(out, difficulty=d, per_class=per_class, seed=seed)
            files = {c: sorted(os.path.join(out, c, f) for f in os.listdir(os.path.join(out, c))) for c in classes}
            images = {c: [cv2.imread(p, cv2.IMREAD_COLOR) for p in files[c]] for c in classes}
            for name, clf in clfs.items():
                found, right = {}, {}
                for c in classes:
                    rs = [clf.classify(img) for img in images[c]]
                    found[c] = sum(r["face"] for r in rs)
                    right[c] = sum(dominant_as_agent(r) == c for r in rs)
                n = sum(len(images[c]) for c in classes)
                cells = [f"{found[c]}/{len(images[c])}" for c in classes]
                cells.append(f"{sum(found.values()) / n:.3f}")
                cells += [f"{right[c]}/{len(images[c])}" for c in classes]
                cells.append(f"{sum(right.values()) / n:.3f}")
                print(f"| {d:g} | {name} | " + " | ".join(cells) + " |")
    print()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=200, help="frames timed per detector (default 200; 0: no latency table)")
    ap.add_argument("--levels", type=float, nargs="*", default=[0, 0.2, 0.4, 0.6, 0.8, 1],
                    help="difficulty levels (none: no accuracy table)")
    ap.add_argument("--per-class", type=int, default=40)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--sets", help="keep the face sets in DIR/dD (reused when there)")
    ap.add_argument("--detectors", default=",".join(DETECTORS))
    ap.add_argument("--box-scale", type=float, help="BlazeFace box_scale (default: the Classifier's)")
    ap.add_argument("--box-shift", type=float, help="BlazeFace box_shift (default: the Classifier's)")
    ap.add_argument("--min-score", type=float, help="BlazeFace min_score (default: the Classifier's)")
    a = ap.parse_args(argv)
    if a.box_scale is not None:
        BLAZE_KWARGS["box_scale"] = a.box_scale
    if a.box_shift is not None:
        BLAZE_KWARGS["box_shift"] = a.box_shift
    if a.min_score is not None:
        BLAZE_KWARGS["min_score"] = a.min_score
    detectors = [d for d in a.detectors.split(",") if d]
    for d in detectors:
        if d not in DETECTORS:
            ap.error(f"unknown detector {d!r}; known: {', '.join(DETECTORS)}")
    cv2.setNumThreads(1)
    if a.frames > 0:
        latency(detectors, frames_640x480(a.frames))
    if a.levels:
        accuracy(detectors, a.levels, a.per_class, a.seed, a.sets)


if __name__ == "__main__":
    main()
