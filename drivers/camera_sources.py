"""Camera sources (`agent.ports.FrameSource`): OpenCV capture and a folder of images. No frame
larger than the camera's size (the robot profile's) reaches the detector:
- frames that come over the link, and the stills of a folder, stay encoded until the detector
  decodes them (agent.method.vision.LandmarkDetector.detect_frame): a file whose header declares
  a larger image is refused before any pixel is decoded, and a file larger than
  `MAX_IMAGE_FILE_BYTES` is not read at all, so a crafted still cannot make the agent allocate
  more than one camera frame;
- a capture (device, video file, stream) is refused at opening when it declares a larger frame
  (a device is first asked for the camera's size). A larger frame that arrives all the same (a
  stream that changes its size) is dropped and counted; OpenCV decodes a capture's frames
  itself, so that one was decoded before it is dropped.

Every frame carries a time stamp: the source's own when it has one (video position, a file
named by its stamp in µs), else the arrival time on the injected clock.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2

from agent.errors import EnvidError, FrameError
from agent.ports import Clock, FrameSource
from agent.types import CameraFrame
from drivers.clock import MonotonicClock
from drivers.image_transfer import TransferLimits

#: The stills a folder may hold: the encodings whose header declares the image's size, so that it
#: is checked before decoding (agent.method.vision.decode_frame).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
#: The largest image file read: as much as a frame over the link may carry.
MAX_IMAGE_FILE_BYTES = TransferLimits().max_size_bytes
#: How a PNG and a JPEG file begin: a file that does not is no still.
_IMAGE_SIGNATURES = (b"\x89PNG\r\n\x1a\n", b"\xff\xd8")


def read_image_file(path: Path, max_bytes: int) -> bytes:
    """The bytes of an image file; FrameError where it cannot be read or holds more than
    `max_bytes` (its size is looked at before reading, and no more than that is ever read: a file
    that grows, or a device, cannot make it read on)."""
    try:
        with path.open("rb") as file:
            size = os.fstat(file.fileno()).st_size
            if size > max_bytes:
                raise FrameError(f"file of {size} bytes, more than {max_bytes}; not read")
            data = file.read(max_bytes + 1)
    except OSError as exc:
        raise FrameError(f"cannot read ({exc.strerror or exc})") from exc
    if len(data) > max_bytes:
        raise FrameError(f"file of more than {max_bytes} bytes; not read further")
    return data


class OpenCvCapture:
    """cv2.VideoCapture of a device index, a video file or a stream URL, whose frames are at most
    max_size_px = (width, height) (module docstring); frames dropped for their size are counted
    in `skipped`.

    Video files stamp frames with their position (ms → µs, from the first frame's arrival);
    devices and streams, which have no usable position, with the arrival time.
    """

    def __init__(self, source: int | str, max_size_px: tuple[int, int], clock: Clock | None = None):
        self.clock = clock or MonotonicClock()
        self.name = str(source)
        self.max_width_px, self.max_height_px = max_size_px
        self.capture = cv2.VideoCapture(source)
        if not self.capture.isOpened():
            raise EnvidError(f"cannot open camera {source!r}: no such device, file or stream")
        if isinstance(source, int):
            self.capture.set(cv2.CAP_PROP_FRAME_WIDTH, self.max_width_px)
            self.capture.set(cv2.CAP_PROP_FRAME_HEIGHT, self.max_height_px)
        # 0 where the source does not say (some streams): then only each frame's size is checked.
        width, height = (int(self.capture.get(p)) for p in (cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT))
        if width > self.max_width_px or height > self.max_height_px:
            self.capture.release()
            raise EnvidError(f"camera {source!r} gives frames of {width}x{height} px, more than the camera's "
                             f"{self.max_width_px}x{self.max_height_px} (the robot profile's camera size)")
        self._is_file = isinstance(source, str) and Path(source).is_file()
        self._origin_us: int | None = None
        self.skipped = 0

    def latest(self) -> CameraFrame | None:
        ok, image = self.capture.read()
        if not ok or image is None:
            return None
        if image.shape[1] > self.max_width_px or image.shape[0] > self.max_height_px:
            self.skipped += 1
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
    """The PNG and JPEG stills of a folder in name order, one per `latest()` call, still encoded
    (module docstring); None when all were shown.

    A file whose name is an integer (`1500000.png`) is stamped with it (µs); others get the
    arrival time. Files that cannot be read, are larger than `max_bytes` or do not begin as a PNG
    or a JPEG does are skipped and counted in `skipped`; the detector refuses the rest that are
    not a whole image of at most the camera's size, as it does a link's frame.
    """

    def __init__(self, folder: str | Path, clock: Clock | None = None, max_bytes: int = MAX_IMAGE_FILE_BYTES):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise EnvidError(f"cannot open image folder {folder}: not a directory")
        self.clock = clock or MonotonicClock()
        self._files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        self._next = 0
        self.max_bytes = max_bytes
        self.skipped = 0

    def latest(self) -> CameraFrame | None:
        while self._next < len(self._files):
            path = self._files[self._next]
            self._next += 1
            encoded = self._still(path)
            if encoded is None:
                self.skipped += 1
                continue
            stamp_us = int(path.stem) if path.stem.isdigit() else self.clock.now_us()
            return CameraFrame(stamp_us=stamp_us, encoded=encoded, source=str(path))
        return None

    def _still(self, path: Path) -> bytes | None:
        """The file's bytes, or None where it cannot be read, is too large or is no PNG or JPEG."""
        try:
            encoded = read_image_file(path, self.max_bytes)
        except FrameError:
            return None
        return encoded if encoded.startswith(_IMAGE_SIGNATURES) else None

    def close(self) -> None:
        self._files = []


def open_camera(spec: str, max_size_px: tuple[int, int], clock: Clock | None = None) -> FrameSource:
    """A camera from text: a device index ("0"), a folder of images, a video file or a URL, whose
    frames are at most max_size_px = (width, height), the camera's size (module docstring)."""
    if spec.isdigit():
        return OpenCvCapture(int(spec), max_size_px, clock)
    path = Path(spec)
    if path.is_dir():
        return ImageFolder(path, clock)
    if "://" not in spec and not path.exists():
        raise EnvidError(f"cannot open camera {spec!r}: no such file, folder or device index")
    return OpenCvCapture(spec, max_size_px, clock)
