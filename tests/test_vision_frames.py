"""Bad frames: typed errors for what is not an image, empty results for images without landmarks,
and encoded frames refused before decoding when they declare more pixels than the camera has."""

import math
import struct
import zlib

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.errors import FrameError
from agent.method.vision import LandmarkDetector, decode_frame, encoded_size
from agent.models.palette import load_palette
from agent.models.robot_profile import load_robot_profile
from agent.models.world import World, WorldLandmark
from agent.types import CameraFrame, HeadState
from drivers.emulator.camera import EmulatedCamera

PROFILE = load_robot_profile("sdr4x")
PALETTE = load_palette(robot="sdr4x")
DETECTOR = LandmarkDetector(PROFILE, PALETTE)
W, H = PROFILE.camera.width_px, PROFILE.camera.height_px
WORLD = World("t", "sdr4x", (-4.0, -4.0, 4.0, 4.0), (0.0, 0.0, 0.0),
              (WorldLandmark("RGB", 1.5, 0.0, math.pi, 0.3),))
FRAME = EmulatedCamera(WORLD, PROFILE, PALETTE).render((0.0, 0.0, 0.0), 0.0, 0.1)
JPEG = cv2.imencode(".jpg", FRAME, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()
PNG = cv2.imencode(".png", FRAME)[1].tobytes()


@pytest.mark.parametrize("bad", [
    None, [[1, 2, 3]], b"abc", np.zeros((0, 0, 3), np.uint8), np.zeros((10, 0, 3), np.uint8),
    np.zeros((H, W), np.uint8), np.zeros((H, W, 4), np.uint8), np.zeros((H, W, 3), np.float32),
    np.zeros((H, W, 3), np.uint16), np.zeros((2, H, W, 3), np.uint8), np.zeros(5, np.uint8),
])
def test_what_is_not_an_image_is_a_frame_error(bad):
    with pytest.raises(FrameError):
        DETECTOR.detect(bad)


@pytest.mark.parametrize("value", [0, 255, 128])
def test_flat_frames_give_nothing(value):
    assert DETECTOR.detect(np.full((H, W, 3), value, np.uint8)) == []


def test_noise_and_tiny_frames_give_nothing():
    rng = np.random.default_rng(0)
    assert DETECTOR.detect(rng.integers(0, 256, (H, W, 3), dtype=np.uint8)) == []
    assert DETECTOR.detect(np.zeros((1, 1, 3), np.uint8)) == []


def test_nan_head_angles_are_a_frame_error():
    with pytest.raises(FrameError):
        DETECTOR.detect(FRAME, float("nan"), 0.0)


def test_views_and_non_contiguous_images_work():
    flipped_twice = FRAME[:, ::-1][:, ::-1]
    assert [o.landmark_id for o in DETECTOR.detect(flipped_twice, 0.0, 0.1)] == ["RGB"]


def test_jpeg_and_png_round_trip_and_detect():
    for data in (JPEG, PNG):
        assert encoded_size(data) == (W, H)
        img = decode_frame(data, W, H)
        assert img.shape == (H, W, 3) and img.dtype == np.uint8
    frame = CameraFrame(stamp_us=42, encoded=JPEG)
    (o,) = DETECTOR.detect_frame(frame, HeadState(40, 0.0, 0.1))
    assert o.landmark_id == "RGB" and o.stamp_us == 42
    assert o.range_m == pytest.approx(1.5, rel=0.04)


def forged_png(width: int, height: int) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    chunk = struct.pack(">I", len(ihdr)) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    return b"\x89PNG\r\n\x1a\n" + chunk + PNG[33:]


def forged_jpeg(width: int, height: int) -> bytes:
    i = JPEG.index(b"\xff\xc0")
    return JPEG[:i + 5] + struct.pack(">HH", height, width) + JPEG[i + 9:]


@pytest.mark.parametrize("data", [forged_png(60_000, 60_000), forged_jpeg(60_000, 60_000),
                                  forged_jpeg(W + 1, H), forged_png(W, H + 1)])
def test_oversized_headers_are_refused_before_decoding(data, monkeypatch):
    def no_decode(*_):
        raise AssertionError("decoder called")
    monkeypatch.setattr(cv2, "imdecode", no_decode)
    with pytest.raises(FrameError, match="refused before decoding"):
        decode_frame(data, W, H)


@pytest.mark.parametrize("data", [
    b"", b"\x00" * 100, b"GIF89a" + b"\x00" * 50, JPEG[:len(JPEG) // 2], PNG[:len(PNG) // 2],
    JPEG[:2], PNG[:10], b"\xff\xd8\xff\xd9", forged_jpeg(0, 0),
    JPEG[:200] + bytes(len(JPEG) - 202) + b"\xff\xd9",
])
def test_garbage_and_truncated_bytes_are_frame_errors(data):
    with pytest.raises(FrameError):
        decode_frame(data, W, H)


def test_encoded_frame_must_be_bytes():
    with pytest.raises(FrameError):
        decode_frame("not bytes", W, H)  # type: ignore[arg-type]  # wrong on purpose: the run-time check
    with pytest.raises(FrameError):
        DETECTOR.detect_frame(CameraFrame(stamp_us=0), HeadState(0, 0.0, 0.0))


@settings(max_examples=150, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(prefix=st.sampled_from([b"", b"\xff\xd8", b"\x89PNG\r\n\x1a\n", JPEG[:300], PNG[:60]]),
       body=st.binary(max_size=400))
def test_fuzzed_bytes_decode_or_raise_frame_error(prefix, body):
    try:
        img = decode_frame(prefix + body, W, H)
    except FrameError:
        return
    assert img.ndim == 3 and img.shape[0] <= H and img.shape[1] <= W


@settings(max_examples=60, derandomize=True, deadline=None)
@given(positions=st.lists(st.integers(0, len(JPEG) - 1), min_size=1, max_size=8),
       values=st.binary(min_size=8, max_size=8))
def test_corrupted_jpegs_decode_or_raise_and_never_crash_the_detector(positions, values):
    data = bytearray(JPEG)
    for pos, val in zip(positions, values, strict=False):
        data[pos] = val
    try:
        img = decode_frame(bytes(data), W, H)
    except FrameError:
        return
    assert isinstance(DETECTOR.detect(img, 0.0, 0.1), list)


@settings(max_examples=60, derandomize=True, deadline=None)
@given(shape=st.lists(st.integers(0, 40), min_size=1, max_size=4),
       dtype=st.sampled_from([np.uint8, np.int16, np.float64, np.bool_]), fill=st.integers(0, 255))
def test_fuzzed_arrays_are_images_or_frame_errors(shape, dtype, fill):
    arr = np.full(shape, fill).astype(dtype)
    try:
        out = DETECTOR.detect(arr)
    except FrameError:
        return
    assert out == []
