"""Camera sources: video file, image folder; stamps and bad input."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from agent.errors import EnvidError, FrameError
from agent.method.vision import LandmarkDetector, decode_frame
from agent.models.palette import load_palette
from agent.models.robot_profile import load_robot_profile
from agent.types import HeadState
from drivers.camera_sources import ImageFolder, OpenCvCapture, open_camera, read_image_file
from tests.link_fakes import ManualClock


def image(value: int) -> np.ndarray:
    img = np.full((48, 64, 3), value, np.uint8)
    img[10:20, 10:30] = (0, 0, 255)
    return img


def test_video_file_frames_carry_the_file_position(tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    assert writer.isOpened()
    for v in (40, 120, 200):
        writer.write(image(v))
    writer.release()
    clock = ManualClock(5_000_000)
    cam = open_camera(str(path), (64, 48), clock)
    assert isinstance(cam, OpenCvCapture)
    frames = []
    while (f := cam.latest()) is not None:
        frames.append(f)
        clock.t_us += 1  # arrival barely moves: the stamps come from the file
    cam.close()
    assert [f.image.shape for f in frames] == [(48, 64, 3)] * 3
    assert [round(float(f.image[40, 50, 0]) / 10) for f in frames] == [4, 12, 20]
    gaps = np.diff([f.stamp_us for f in frames])
    np.testing.assert_allclose(gaps, 100_000, atol=1_000)  # 10 fps


def test_image_folder_in_name_order_with_stamps_from_names(tmp_path):
    cv2.imwrite(str(tmp_path / "0002000.png"), image(20))
    cv2.imwrite(str(tmp_path / "0001000.png"), image(10))
    cv2.imwrite(str(tmp_path / "later.jpg"), image(30))
    (tmp_path / "broken.png").write_bytes(b"not an image")
    (tmp_path / "notes.txt").write_text("ignored")
    cam = open_camera(str(tmp_path), (64, 48), ManualClock(7))
    assert isinstance(cam, ImageFolder)
    frames = []
    while (f := cam.latest()) is not None:
        frames.append(f)
    assert [f.stamp_us for f in frames] == [1000, 2000, 7]
    assert all(f.image is None for f in frames)  # still encoded: the detector decodes them
    decoded = [decode_frame(f.encoded, 64, 48) for f in frames[:2]]
    assert [int(d[40, 50, 0]) for d in decoded] == [10, 20]
    assert cam.skipped == 1


def test_an_image_folder_reads_no_oversized_file_and_its_forged_headers_are_refused_before_decoding(tmp_path):
    """A file beyond the byte limit is skipped unread (a sparse file of 2 MiB here); a small PNG whose
    header declares 100 000 × 100 000 px reaches the detector still encoded, which refuses it
    against the camera's size before decoding; BMP and TIFF files are not stills of a folder."""
    with open(tmp_path / "0001.png", "wb") as f:
        f.truncate(2 << 20)
    forged = bytearray(cv2.imencode(".png", image(50))[1].tobytes())
    forged[16:24] = (100_000).to_bytes(4, "big") * 2
    (tmp_path / "0002.png").write_bytes(bytes(forged))
    cv2.imwrite(str(tmp_path / "0003.bmp"), image(60))
    cv2.imwrite(str(tmp_path / "0004.tif"), image(70))
    cam = ImageFolder(tmp_path, ManualClock(0))
    frame = cam.latest()
    assert frame is not None and frame.stamp_us == 2 and cam.latest() is None
    assert cam.skipped == 1  # the oversized file; the others are not images of the folder
    profile = load_robot_profile("aibo")
    with pytest.raises(FrameError, match="refused before decoding"):
        LandmarkDetector(profile, load_palette(robot=profile.name)).detect_frame(frame, HeadState(0, 0.0, 0.0))


def test_reading_an_image_file_stops_at_its_limit(tmp_path):
    path = tmp_path / "a.png"
    path.write_bytes(b"x" * 100)
    assert read_image_file(path, 100) == b"x" * 100
    with pytest.raises(FrameError, match="more than 99"):
        read_image_file(path, 99)
    with pytest.raises(FrameError, match="cannot read"):
        read_image_file(tmp_path / "missing.png", 100)
    if Path("/dev/zero").exists():  # a device: no size to look at, and never read past the limit
        with pytest.raises(FrameError, match="more than 1000 bytes"):
            read_image_file(Path("/dev/zero"), 1000)


@pytest.mark.parametrize("spec", ["/no/such/clip.avi", "99", "no-such-folder"])
def test_missing_cameras_raise_one_clear_error(spec):
    with pytest.raises(EnvidError, match="cannot open camera"):
        open_camera(spec, (64, 48))


def test_image_folder_that_is_not_a_folder(tmp_path):
    with pytest.raises(EnvidError, match="not a directory"):
        ImageFolder(tmp_path / "missing")


def test_a_capture_larger_than_the_camera_is_refused_at_opening_and_larger_frames_are_dropped(tmp_path):
    """A video that declares frames beyond the camera's size is refused before a frame is read;
    one that arrives all the same (a stream changing its size) is dropped and counted."""
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    writer.write(image(40))
    writer.release()
    with pytest.raises(EnvidError, match="64x48 px, more than the camera's 63x48"):
        open_camera(str(path), (63, 48))
    with pytest.raises(EnvidError, match="more than the camera's 64x47"):
        open_camera(str(path), (64, 47))
    cam = open_camera(str(path), (64, 48))
    assert isinstance(cam, OpenCvCapture)

    class Stream:  # a source whose frames grow after it opened
        def read(self):
            return True, np.zeros((96, 128, 3), np.uint8)

    cam.capture.release()
    cam.capture = Stream()
    assert cam.latest() is None and cam.skipped == 1
