"""Frame sources for the live affect process: ``camera[:INDEX]``, ``video:FILE``,
``images:DIR``. Every frame is an HxWx3 uint8 BGR numpy array."""

from __future__ import annotations

import os
import time
from typing import List, Optional, Tuple

import cv2
import numpy as np

#: File name endings read by ``images:DIR`` (case-insensitive); other files are ignored.
IMAGE_EXTENSIONS: Tuple[str, ...] = (
    ".jpg", ".jpeg", ".jpe", ".png", ".bmp", ".dib", ".tif", ".tiff", ".webp",
    ".ppm", ".pgm", ".pbm", ".pnm", ".jp2", ".sr", ".ras",
)

Frame = Tuple[int, float, np.ndarray]


def _quiet_capture(target) -> cv2.VideoCapture:
    """cv2.VideoCapture(target) without OpenCV's warnings on stderr (a failure is
    reported as a SourceError instead)."""
    log = getattr(getattr(cv2, "utils", None), "logging", None)
    if log is None:
        return cv2.VideoCapture(target)
    old = log.getLogLevel()
    log.setLogLevel(log.LOG_LEVEL_ERROR)
    try:
        return cv2.VideoCapture(target)
    finally:
        log.setLogLevel(old)


class SourceError(RuntimeError):
    """A frame source cannot be opened or read; the message names the source
    (as given, e.g. ``video:/tmp/a.mp4``) and what is wrong."""


class FrameSource:
    """Frames from a camera, a video file or a folder of images.

    >>> src = FrameSource.open("video:clip.mp4")
    >>> while (item := src.read()) is not None:
    ...     frame_number, timestamp_s, frame = item

    Specs: ``camera`` or ``camera:INDEX`` (an OpenCV device index, default 0),
    ``video:FILE``, ``images:DIR``. ``read()`` returns ``(frame_number,
    timestamp_s, frame)`` with frame numbers counting from 0, or ``None`` at the
    end of a video or folder (a camera has no end; a camera that stops
    delivering raises SourceError). Timestamps: video: the frame's position
    (CAP_PROP_POS_MSEC / 1000); camera: ``time.monotonic()`` when the frame was
    read; images: frame number / ``fps``.

    ``images:DIR`` reads the files of DIR (not its subfolders) whose names end in
    one of IMAGE_EXTENSIONS, sorted by name (plain string order); files that
    cannot be decoded are skipped and counted in ``skipped`` (their paths in
    ``skipped_paths``); ``current_path`` is the file of the last frame read.
    Opening fails with SourceError for a camera that cannot be opened, a missing
    or undecodable video, a missing folder, or a folder with no image files; a
    folder none of whose image files decode raises SourceError from ``read``.
    """

    def __init__(self, spec: str, kind: str, target: str, fps: float) -> None:
        self.spec = spec
        self.kind = kind  # "camera" | "video" | "images"
        self.target = target
        self.fps = fps
        self.frame_number = 0  # number of the next frame
        self.skipped = 0
        self.skipped_paths: List[str] = []
        self.current_path: Optional[str] = None
        self._cap: Optional[cv2.VideoCapture] = None
        self._files: List[str] = []
        self._next_file = 0
        self._pending: Optional[Tuple[float, np.ndarray]] = None
        self._ended = False

    # -- opening ---------------------------------------------------------------

    @classmethod
    def open(cls, spec: str, fps: float = 1.0) -> "FrameSource":
        """Parse ``spec`` and open the source; raise SourceError naming it and what
        is wrong (also for a malformed spec); ValueError for a bad ``fps``."""
        if not isinstance(spec, str):
            raise ValueError(f"frame source spec must be a string, got {type(spec).__name__}")
        if not (isinstance(fps, (int, float)) and fps > 0 and np.isfinite(fps)):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        kind, sep, target = spec.partition(":")
        if kind == "camera":
            target = target.strip() if sep else "0"
            if not target.isdigit():
                raise SourceError(f"frame source {spec!r}: camera index must be a non-negative integer, e.g. camera:0")
            src = cls(spec, "camera", target, float(fps))
            src._open_camera(int(target))
        elif kind == "video":
            if not target:
                raise SourceError(f"frame source {spec!r}: expected video:FILE")
            src = cls(spec, "video", target, float(fps))
            src._open_video(target)
        elif kind == "images":
            if not target:
                raise SourceError(f"frame source {spec!r}: expected images:DIR")
            src = cls(spec, "images", target, float(fps))
            src._open_images(target)
        else:
            raise SourceError(
                f"frame source {spec!r}: unknown kind {kind!r}; expected camera[:INDEX], video:FILE or images:DIR"
            )
        return src

    def _open_camera(self, index: int) -> None:
        cap = _quiet_capture(index)
        if not cap.isOpened():
            cap.release()
            raise SourceError(f"{self.spec}: cannot open camera {index} (no such device, or it is busy or not permitted)")
        self._cap = cap

    def _open_video(self, path: str) -> None:
        if not os.path.exists(path):
            raise SourceError(f"{self.spec}: no such file {path}")
        if os.path.isdir(path):
            raise SourceError(f"{self.spec}: {path} is a directory, not a video file (use images:{path})")
        if not os.access(path, os.R_OK):
            raise SourceError(f"{self.spec}: {path} is not readable (permission denied)")
        cap = _quiet_capture(path)
        if not cap.isOpened():
            cap.release()
            raise SourceError(f"{self.spec}: cannot decode {path} as a video (not a video file, or an unsupported codec)")
        ok, frame = cap.read()
        if not ok or frame is None:
            cap.release()
            raise SourceError(f"{self.spec}: {path} opened but has no decodable frame")
        self._cap = cap
        self._pending = (self._video_time(), frame)

    def _open_images(self, path: str) -> None:
        if not os.path.exists(path):
            raise SourceError(f"{self.spec}: no such directory {path}")
        if not os.path.isdir(path):
            raise SourceError(f"{self.spec}: {path} is not a directory")
        try:
            names = sorted(os.listdir(path))
        except OSError as e:
            raise SourceError(f"{self.spec}: cannot list {path}: {e.strerror or e}") from e
        files = [
            os.path.join(path, n) for n in names
            if not n.startswith(".") and n.lower().endswith(IMAGE_EXTENSIONS)
            and os.path.isfile(os.path.join(path, n))
        ]
        if not files:
            raise SourceError(
                f"{self.spec}: directory {path} contains no image files "
                f"({len(names)} entries; looked for {', '.join(IMAGE_EXTENSIONS[:4])}, ...)"
            )
        self._files = files

    # -- reading ---------------------------------------------------------------

    def _video_time(self) -> float:
        assert self._cap is not None
        return float(self._cap.get(cv2.CAP_PROP_POS_MSEC)) / 1000.0

    def read(self) -> Optional[Frame]:
        """The next ``(frame_number, timestamp_s, frame)``, or None at the end."""
        if self._ended:
            return None
        if self.kind == "images":
            return self._read_image()
        if self._cap is None:
            raise SourceError(f"{self.spec}: source is closed")
        if self.kind == "camera":
            ok, frame = self._cap.read()
            t = time.monotonic()
            if not ok or frame is None:
                raise SourceError(f"{self.spec}: camera stopped delivering frames (disconnected?)")
            return self._emit(t, frame)
        # video
        if self._pending is not None:
            t, frame = self._pending
            self._pending = None
            return self._emit(t, frame)
        ok, frame = self._cap.read()
        if not ok or frame is None:
            self._ended = True
            return None
        return self._emit(self._video_time(), frame)

    def _read_image(self) -> Optional[Frame]:
        while self._next_file < len(self._files):
            path = self._files[self._next_file]
            self._next_file += 1
            frame = cv2.imread(path, cv2.IMREAD_COLOR)
            if frame is None or frame.size == 0:
                self.skipped += 1
                self.skipped_paths.append(path)
                continue
            self.current_path = path
            return self._emit(self.frame_number / self.fps, frame)
        self._ended = True
        if self.frame_number == 0:
            raise SourceError(
                f"{self.spec}: none of the {len(self._files)} image files in {self.target} could be decoded"
            )
        return None

    def _emit(self, t: float, frame: np.ndarray) -> Frame:
        n = self.frame_number
        self.frame_number += 1
        return (n, t, frame)

    # -- misc ------------------------------------------------------------------

    @property
    def image_count(self) -> int:
        """Number of image files found (``images:`` only; 0 otherwise)."""
        return len(self._files)

    def close(self) -> None:
        """Release the camera or video file; later reads return None."""
        if self._cap is not None:
            self._cap.release()
            self._cap = None
        self._pending = None
        self._ended = True

    def __enter__(self) -> "FrameSource":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __iter__(self):
        while (item := self.read()) is not None:
            yield item

    def __repr__(self) -> str:
        return f"FrameSource({self.spec!r}, next frame {self.frame_number})"
