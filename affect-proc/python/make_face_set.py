"""Build a face set for ``affectrl run|reproduce --affect faces:DIR`` from the photos
and video frames the pinned test-data packages ship (see affectrl_face/faceset.py
for the images and the augmentations). Nothing is downloaded.

    .venv/bin/python affect-proc/python/make_face_set.py OUT --difficulty 0.5 [--per-class 40] [--seed 1]
"""

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from affectrl_face import faceset  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", help="folder to create (must not exist or be empty)")
    ap.add_argument("--difficulty", type=float, required=True, help="augmentation strength in [0, 1]")
    ap.add_argument("--per-class", type=int, default=40, help="images per class (default 40)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the augmentations (default 1)")
    a = ap.parse_args()
    try:
        m = faceset.build(a.out, difficulty=a.difficulty, per_class=a.per_class, seed=a.seed)
    except (ValueError, FileExistsError, RuntimeError) as e:
        print(f"make_face_set: {e}", file=sys.stderr)
        return 2
    print(f"{a.out}: {len(m['files'])} images ({a.per_class} per class), difficulty {a.difficulty}, seed {a.seed}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
