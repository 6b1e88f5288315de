"""`envid detect IMAGE… [--robot PROFILE] [--palette FILE] [--max-size WxH] [--json] [--draw OUT_DIR]`.

Prints the landmarks found in each image (range, bearing and box); with --draw, writes each
image with its colour regions (thin boxes in the region's colour), its landmarks (thick
boxes) and their ids, to check and calibrate a palette on a new robot.

An image that cannot be read or decoded (missing, corrupt, larger than --max-size, or a file of
more than 4 bytes per pixel of that size, at least 1 MiB: not read) is reported on stderr (and in
--json as an entry with "error") and skipped; the others are still analysed.
Exit status: 0, every image analysed; 1, some skipped; 2, none could be analysed. Stills may be larger than the camera's
frames (a photo from another camera, a full-resolution capture): --max-size sets the largest
size decoded (default: the robot's camera, the limit a live frame has); the camera model is
scaled to each image's size.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import cv2
import numpy as np

from agent.errors import ConfigError, FrameError
from agent.method.vision import Candidate, LandmarkDetector, Regions, decode_frame
from agent.models.palette import Palette, load_palette
from agent.models.robot_profile import load_robot_profile
from agent.runtime.json_text import json_text, versioned
from agent.types import Observation
from drivers.camera_sources import MAX_IMAGE_FILE_BYTES, read_image_file


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("detect", help="find colour landmarks in images", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("images", nargs="+", metavar="IMAGE", help="JPEG or PNG files")
    p.add_argument("--robot", default="rover", metavar="PROFILE",
                   help="robot profile name or file (camera and head model); default: rover")
    p.add_argument("--palette", metavar="FILE", help="palette file; default: configs/landmarks.yaml")
    p.add_argument("--pan-deg", type=float, default=0.0, help="head pan when the image was taken")
    p.add_argument("--tilt-deg", type=float, default=0.0, help="head tilt (positive down)")
    p.add_argument("--max-size", type=_size, metavar="WxH",
                   help="largest image decoded, e.g. 4000x3000 (default: the camera's frame size)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object whose `images` list has one entry per image")
    p.add_argument("--draw", metavar="OUT_DIR", help="write annotated copies of the images here")
    p.set_defaults(run=run)


def _size(text: str) -> tuple[int, int]:
    width, sep, height = text.lower().partition("x")
    if not (sep and width.isdigit() and height.isdigit() and 0 < int(width) <= 65535 and 0 < int(height) <= 65535):
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels (1..65535 each), got {text!r}")
    return int(width), int(height)


def observation_json(o: Observation) -> dict:
    return {"id": o.landmark_id, "range_m": round(o.range_m, 4), "bearing_rad": round(o.bearing_rad, 5),
            "box": list(o.box_px) if o.box_px else None,
            "cov_rb": [[float(f"{v:.6g}") for v in row] for row in o.cov_rb.tolist()]}


def draw(image: np.ndarray, palette: Palette, regions: Regions, candidates: list[Candidate],
         observations: list[Observation]) -> np.ndarray:
    """A copy of `image` with regions, landmark boxes and ids drawn on it."""
    out = image.copy()
    for cls, (x, y, w, h) in zip(regions.cls, regions.box, strict=True):
        colour = palette.classes[cls - 1].bgr
        cv2.rectangle(out, (int(x), int(y)), (int(x + w - 1), int(y + h - 1)), colour, 1)
    measured = {o.box_px: o for o in observations}
    for c in candidates:
        x, y, w, h = c.box_px
        cv2.rectangle(out, (x - 2, y - 2), (x + w + 1, y + h + 1), (255, 255, 255), 2)
        o = measured.get(c.box_px)
        label = c.landmark_id + (f" {o.range_m:.2f}m {math.degrees(o.bearing_rad):+.1f}deg" if o else "")
        cv2.putText(out, label, (x, max(y - 5, 10)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1,
                    cv2.LINE_AA)
    return out


def run(args: argparse.Namespace) -> int:
    profile = load_robot_profile(args.robot)
    palette = load_palette(args.palette, robot=profile.name)
    detector = LandmarkDetector(profile, palette)
    out_dir = Path(args.draw) if args.draw else None
    if out_dir is not None:
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(str(out_dir), "", f"cannot create the output folder ({exc.strerror})") from exc
    max_width, max_height = args.max_size or (profile.camera.width_px, profile.camera.height_px)
    # An encoded still is smaller than its pixels (3 bytes each; a PNG or JPEG of noise at most a
    # little more): a larger file is not read.
    max_bytes = max(MAX_IMAGE_FILE_BYTES, 4 * max_width * max_height)
    results: list[dict] = []
    skipped = 0
    for index, name in enumerate(args.images):
        path = Path(name)
        try:
            image = decode_frame(read_image_file(path, max_bytes), max_width, max_height)
        except FrameError as exc:
            skipped += 1
            print(f"envid detect: {name}: skipped: {exc}", file=sys.stderr)
            results.append({"image": name, "error": str(exc), "observations": []})
            continue
        regions, candidates, observations = detector.analyse(
            image, math.radians(args.pan_deg), math.radians(args.tilt_deg))
        results.append({"image": name, "observations": [observation_json(o) for o in observations]})
        if not args.json:
            print(f"{name}: {len(observations)} landmark(s), {len(regions)} colour region(s)")
            for o in observations:
                bearing_deg = math.degrees(o.bearing_rad)
                print(f"  {o.landmark_id:<6} range {o.range_m:6.2f} m  bearing {bearing_deg:+6.1f} deg"
                      f"  box {o.box_px}")
        if out_dir is not None:
            target = out_dir / f"{index:03d}_{path.parent.name}_{path.stem}.png"
            if not cv2.imwrite(str(target), draw(image, palette, regions, candidates, observations)):
                raise ConfigError(str(target), "", "cannot write the annotated image")
    if args.json:
        print(json_text(versioned({"images": results})))
    if skipped == len(args.images):
        raise FrameError(f"no image could be analysed ({skipped} skipped)")
    if skipped:
        print(f"envid detect: {skipped} of {len(args.images)} image(s) skipped", file=sys.stderr)
    return 1 if skipped else 0
