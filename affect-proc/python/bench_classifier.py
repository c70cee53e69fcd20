#!/usr/bin/env python3
"""Per-frame latency of affectrl_face.Classifier on a video.

    .venv/bin/python affect-proc/python/bench_classifier.py [VIDEO] [--frames N]
        [--detector blazeface] [--detect-width 320] [--threads 1] [--warmup 5]

VIDEO defaults to py-feat's WolfgangLanger_Pexels.mp4 (640x360, 472 frames).
Prints p50/p99/max of detection and classification time per frame (classify
counts only frames with a face), decode time, and how often a face was found.
Measures, asserts nothing.
"""

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402

from affectrl_face import Classifier, FrameSource, dominant  # noqa: E402


def stats(name, values):
    if not values:
        return f"{name:>9}: no samples"
    a = np.asarray(values)
    return (
        f"{name:>9}: p50 {np.percentile(a, 50):7.2f} ms  p99 {np.percentile(a, 99):7.2f} ms  "
        f"max {a.max():7.2f} ms  mean {a.mean():7.2f} ms  (n={a.size})"
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("video", nargs="?", help="video file (default: py-feat WolfgangLanger_Pexels.mp4)")
    ap.add_argument("--frames", type=int, default=0, help="stop after N frames (0: whole video)")
    ap.add_argument("--detector", default="blazeface", help="blazeface (default), blazeface-full or haar")
    ap.add_argument("--detect-width", type=int, default=320, help="Haar's detection width")
    ap.add_argument("--threads", type=int, default=1, help="LiteRT threads")
    ap.add_argument("--warmup", type=int, default=5, help="frames classified before timing")
    args = ap.parse_args(argv)

    if args.video is None:
        from affectrl_face import testdata

        args.video = testdata.wolfgang_langer_mp4()

    t = time.perf_counter()
    clf = Classifier(detector=args.detector, detect_width=args.detect_width, num_threads=args.threads)
    init_ms = (time.perf_counter() - t) * 1e3

    src = FrameSource.open("video:" + args.video)
    detect, classify, decode, total = [], [], [], []
    faces = frames = 0
    counts = {}
    while True:
        t0 = time.perf_counter()
        item = src.read()
        t1 = time.perf_counter()
        if item is None or (args.frames and frames >= args.frames + args.warmup):
            break
        n, _ts, frame = item
        r = clf.classify(frame)
        t2 = time.perf_counter()
        frames += 1
        if n < args.warmup:
            continue
        decode.append((t1 - t0) * 1e3)
        detect.append(r["detect_ms"])
        total.append((t2 - t1) * 1e3)
        if r["face"]:
            faces += 1
            classify.append(r["classify_ms"])
            name = dominant(r["intensities"])[0]
            counts[name] = counts.get(name, 0) + 1
    src.close()

    h, w = frame.shape[:2]
    timed = len(detect)
    print(f"video {args.video} ({w}x{h}), {timed} frames timed after {args.warmup} warm-up")
    print(f"classifier init {init_ms:.0f} ms; detector {args.detector}, detect width {args.detect_width}, LiteRT threads {args.threads}")
    print(stats("decode", decode))
    print(stats("detect", detect))
    print(stats("classify", classify))
    print(stats("total", total))
    print(f"face found on {faces}/{timed} frames; dominant: "
          + ", ".join(f"{k} {v}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1])))


if __name__ == "__main__":
    main()
