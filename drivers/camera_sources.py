"""Camera sources (`agent.ports.FrameSource`): OpenCV capture and a folder of images. (Frames that
come over the link stay encoded until the detector decodes them, within the camera's size:
agent.method.vision.LandmarkDetector.detect_frame.)

Every frame carries a time stamp: the source's own when it has one (video position, a file
named by its stamp in µs), else the arrival time on the injected clock.
"""

from __future__ import annotations

from pathlib import Path

import cv2

from agent.errors import EnvidError
from agent.ports import Clock, FrameSource
from agent.types import CameraFrame
from drivers.clock import MonotonicClock

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".pgm", ".tif", ".tiff")


class OpenCvCapture:
    """cv2.VideoCapture of a device index, a video file or a stream URL.

    Video files stamp frames with their position (ms → µs, from the first frame's arrival);
    devices and streams, which have no usable position, with the arrival time.
    """

    def __init__(self, source: int | str, clock: Clock | None = None):
        self.clock = clock or MonotonicClock()
        self.name = str(source)
        self.capture = cv2.VideoCapture(source)
        if not self.capture.isOpened():
            raise EnvidError(f"cannot open camera {source!r}: no such device, file or stream")
        self._is_file = isinstance(source, str) and Path(source).is_file()
        self._origin_us: int | None = None

    def latest(self) -> CameraFrame | None:
        ok, image = self.capture.read()
        if not ok or image is None:
            return None
        now_us = self.clock.now_us()
        stamp_us = now_us
        if self._is_file:
            if self._origin_us is None:
                self._origin_us = now_us
            stamp_us = self._origin_us + int(self.capture.get(cv2.CAP_PROP_POS_MSEC) * 1000)
        return CameraFrame(stamp_us=stamp_us, image=image, source=self.name)

    def close(self) -> None:
        self.capture.release()


class ImageFolder:
    """The images of a folder in name order, one per `latest()` call; None when all were shown.

    A file whose name is an integer (`1500000.png`) is stamped with it (µs); others get the
    arrival time. Unreadable files are skipped and counted in `skipped`.
    """

    def __init__(self, folder: str | Path, clock: Clock | None = None):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise EnvidError(f"cannot open image folder {folder}: not a directory")
        self.clock = clock or MonotonicClock()
        self._files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        self._next = 0
        self.skipped = 0

    def latest(self) -> CameraFrame | None:
        while self._next < len(self._files):
            path = self._files[self._next]
            self._next += 1
            image = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if image is None:
                self.skipped += 1
                continue
            stamp_us = int(path.stem) if path.stem.isdigit() else self.clock.now_us()
            return CameraFrame(stamp_us=stamp_us, image=image, source=str(path))
        return None

    def close(self) -> None:
        self._files = []


def open_camera(spec: str, clock: Clock | None = None) -> FrameSource:
    """A camera from text: a device index ("0"), a folder of images, a video file or a URL."""
    if spec.isdigit():
        return OpenCvCapture(int(spec), clock)
    path = Path(spec)
    if path.is_dir():
        return ImageFolder(path, clock)
    if "://" not in spec and not path.exists():
        raise EnvidError(f"cannot open camera {spec!r}: no such file, folder or device index")
    return OpenCvCapture(spec, clock)
