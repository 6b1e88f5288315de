"""Camera sources: video file, image folder, MAVLink frames; stamps and bad input."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from agent.errors import EnvidError
from drivers.camera_sources import ImageFolder, OpenCvCapture, open_camera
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
    cam = open_camera(str(path), clock)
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
    cam = open_camera(str(tmp_path), ManualClock(7))
    assert isinstance(cam, ImageFolder)
    frames = []
    while (f := cam.latest()) is not None:
        frames.append(f)
    assert [f.stamp_us for f in frames] == [1000, 2000, 7]
    assert [int(f.image[40, 50, 0]) for f in frames[:2]] == [10, 20]
    assert cam.skipped == 1


@pytest.mark.parametrize("spec", ["/no/such/clip.avi", "99", "no-such-folder"])
def test_missing_cameras_raise_one_clear_error(spec):
    with pytest.raises(EnvidError, match="cannot open camera"):
        open_camera(spec)


def test_image_folder_that_is_not_a_folder(tmp_path):
    with pytest.raises(EnvidError, match="not a directory"):
        ImageFolder(tmp_path / "missing")
