"""The landmark palette: colour classes, the landmark layout and its physical size.

A landmark is K primitives (rectangles) in K different colours, side by side or stacked; its
id is the colour letters read left to right (top to bottom when stacked) as seen facing it.
Loaded from configs/landmarks.yaml (see configs/README.md); per-robot overrides adjust the
class thresholds and the mounting height for one robot's camera and world.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from agent.config_files import CONFIG_DIR, Section, load_yaml

DEFAULT_PALETTE = CONFIG_DIR / "landmarks.yaml"
ARRANGEMENTS = ("side_by_side", "stacked")


@dataclass(frozen=True)
class ColourClass:
    """One colour: letter (as in landmark ids), name, render colour and HSV acceptance box.

    hue_deg: (start, end) in degrees 0-360, read counter-clockwise; start > end wraps through 0.
    sat_min, val_min: minima on the 0-255 scale.
    """

    letter: str
    name: str
    bgr: tuple[int, int, int]
    hue_deg: tuple[float, float]
    sat_min: int
    val_min: int

    def contains(self, hue_deg: np.ndarray, sat: np.ndarray, val: np.ndarray) -> np.ndarray:
        """Boolean mask of the HSV samples (any equal shapes) inside this class."""
        lo, hi = self.hue_deg
        in_hue = (hue_deg >= lo) & (hue_deg <= hi) if lo <= hi else (hue_deg >= lo) | (hue_deg <= hi)
        return in_hue & (sat >= self.sat_min) & (val >= self.val_min)


@dataclass(frozen=True)
class LandmarkLayout:
    """K primitives of width_m × height_m, gap_m apart, side by side or stacked.

    mount_height_m: the landmarks' centre height above the floor where known (else None).
    """

    primitives: int
    arrangement: str
    width_m: float
    height_m: float
    gap_m: float
    mount_height_m: float | None = None

    @property
    def stacked(self) -> bool:
        return self.arrangement == "stacked"

    def offsets_m(self) -> np.ndarray:
        """(K,) centre offset of each primitive from the landmark centre along the reading axis, m.

        Positive = further along the reading direction (to the right, or down when stacked).
        """
        pitch = (self.height_m if self.stacked else self.width_m) + self.gap_m
        return (np.arange(self.primitives) - (self.primitives - 1) / 2.0) * pitch


@dataclass(frozen=True)
class Palette:
    """Colour classes (class index i+1 = classes[i]; 0 = no class), layout and the known ids.

    known_ids: when non-empty, only these codes are landmarks; otherwise any sequence of
    K distinct colour letters is. unique_ids: whether every code stands for one landmark at a
    site; False for a palette of few codes that many landmarks share (the detector then reports
    each code as a class, agent.types.Observation.class_id, not as an identity).
    """

    name: str
    classes: tuple[ColourClass, ...]
    layout: LandmarkLayout
    known_ids: tuple[str, ...] = ()
    unique_ids: bool = True

    @cached_property
    def letters(self) -> str:
        """The class letters in class order (index i ↔ class i + 1)."""
        return "".join(c.letter for c in self.classes)

    def colour(self, letter: str) -> ColourClass:
        for c in self.classes:
            if c.letter == letter:
                return c
        raise KeyError(f"no colour class {letter!r} in palette {self.name!r}")

    def is_valid_id(self, code: str) -> bool:
        """True if `code` can be a landmark id under this palette."""
        if self.known_ids:
            return code in self.known_ids
        letters = set(code)
        return len(code) == self.layout.primitives and len(letters) == len(code) and letters <= self._letter_set

    @cached_property
    def _letter_set(self) -> frozenset[str]:
        return frozenset(self.letters)

    def classify_hsv(self, hue_deg: np.ndarray, sat: np.ndarray, val: np.ndarray) -> np.ndarray:
        """uint8 class index per sample (0 = none); the first matching class wins."""
        out = np.zeros(np.shape(hue_deg), dtype=np.uint8)
        for index, c in reversed(list(enumerate(self.classes, start=1))):
            out[c.contains(hue_deg, sat, val)] = index
        return out


def _colour(letter: str, s: Section, base: ColourClass | None) -> ColourClass:
    def get(key: str, read: Any) -> Any:
        return read() if base is None or s.has(key) else getattr(base, key)

    bgr = get("bgr", lambda: s.floats("bgr", 3))
    if any(not 0 <= v <= 255 for v in bgr):
        raise s.error("bgr", "expected three values in 0..255")
    hue = get("hue_deg", lambda: s.floats("hue_deg", 2))
    if any(not 0 <= v <= 360 for v in hue):
        raise s.error("hue_deg", "expected [start, end] in degrees 0..360")
    colour = ColourClass(
        letter, get("name", lambda: s.str("name")), tuple(round(v) for v in bgr),
        (float(hue[0]), float(hue[1])),
        get("sat_min", lambda: s.int("sat_min", min=0, max=255)),
        get("val_min", lambda: s.int("val_min", min=0, max=255)),
    )
    s.done()
    return colour


def _layout(s: Section, base: LandmarkLayout | None) -> LandmarkLayout:
    def get(key: str, read: Any) -> Any:
        return read() if base is None or s.has(key) else getattr(base, key)

    mount = base.mount_height_m if base is not None else None
    if s.has("mount_height_m") and s.raw("mount_height_m") is not None:
        mount = s.float("mount_height_m", min=0.0)
    layout = LandmarkLayout(
        get("primitives", lambda: s.int("primitives", 3, min=2, max=6)),
        get("arrangement", lambda: s.choice("arrangement", ARRANGEMENTS, "side_by_side")),
        get("width_m", lambda: s.float("width_m", positive=True)),
        get("height_m", lambda: s.float("height_m", positive=True)),
        get("gap_m", lambda: s.float("gap_m", 0.0, min=0.0)),
        mount,
    )
    s.done()
    return layout


def _classes(s: Section, base: tuple[ColourClass, ...] | None) -> tuple[ColourClass, ...]:
    by_letter = {c.letter: c for c in base or ()}
    for letter in s.data:
        if not (isinstance(letter, str) and len(letter) == 1 and letter.isalpha() and letter.isupper()):
            raise s.error(str(letter), "expected a colour letter (one capital letter)")
        if base is not None and letter not in by_letter:
            raise s.error(letter, "override of a colour class the palette does not define")
        by_letter[letter] = _colour(letter, s.section(letter), by_letter.get(letter))
    s.done()
    if len(by_letter) < 2:
        raise s.error("", "expected at least two colour classes")
    return tuple(by_letter.values())


def _check(palette: Palette, s: Section) -> Palette:
    if palette.layout.primitives > len(palette.classes):
        raise s.error("layout.primitives", f"expected at most {len(palette.classes)} (one colour each)")
    letters = palette.letters
    for code in palette.known_ids:
        if (len(code) != palette.layout.primitives or len(set(code)) != len(code)
                or any(ch not in letters for ch in code)):
            raise s.error("ids", f"{code!r} is not {palette.layout.primitives} distinct letters of {letters}")
    return palette


def load_palette(path: str | Path | None = None, robot: str | None = None) -> Palette:
    """Load a palette file (default configs/landmarks.yaml), applying `robot`'s overrides if any.

    ConfigError names the file and key on any fault.
    """
    path = Path(path) if path is not None else DEFAULT_PALETTE
    top = Section(load_yaml(path), str(path))
    name = top.str("name", path.stem)
    top.choice("colour_space", ("hsv",), "hsv")
    classes = _classes(top.section("classes"), None)
    layout = _layout(top.section("layout"), None)
    ids_raw = top.raw("ids", [])
    if not isinstance(ids_raw, list) or not all(isinstance(v, str) for v in ids_raw):
        raise top.error("ids", "expected a list of colour codes")
    palette = _check(Palette(name, classes, layout, tuple(ids_raw), top.bool("unique_ids", True)), top)
    robots = top.section("robots", {})
    # Every robot's overrides are applied (so a typo in any of them fails at load time).
    variants = {str(k): _override(palette, robots.section(str(k))) for k in robots.data}
    robots.done()
    top.done()
    return variants.get(robot, palette) if robot is not None else palette


def _override(palette: Palette, s: Section) -> Palette:
    if s.has("classes"):
        palette = replace(palette, classes=_classes(s.section("classes"), palette.classes))
    if s.has("layout"):
        palette = replace(palette, layout=_layout(s.section("layout"), palette.layout))
    s.done()
    return _check(palette, s)
