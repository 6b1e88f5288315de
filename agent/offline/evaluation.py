"""Evaluation suites and their scoring (pure: worlds in, numbers out).

Suites: `paper-aibo` (three places, the same four landmarks), `paper-sdr4x` (the ten maps a–j),
`random` (generated worlds drawn from a shared pool of landmark ids, with near-duplicates that
differ by two exchanged or one moved landmark), `overlap` (rooms that share part of their layout:
a room, its left half as a room of its own, and a copy with half its landmarks replaced),
`collinear` (rows of posts along one wall, each room with a reversed-spacing twin: the same room
turned by a half turn but for the facings, `collinear_worlds`), or any folder of world files. The robustness
suite (`envid eval robust`) visits the paper suites' worlds under odometry faults; its runs
carry the name of their condition.

Landmarks that look alike (`Looks`): the random suite's rooms with every landmark showing one of
K class codes shared by all rooms (`classes`), or one of n − 1 codes of its room's own
(`duplicates`); the paper suites with every landmark showing its colour class (`colour_classes`:
the set of its colours, order not read). Such a landmark is named `<class>#<k>` (k = 1, 2, ... in
the room's order) and the emulator reports it as one of its class it cannot tell apart.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, replace
from itertools import permutations
from pathlib import Path

import numpy as np

from agent.config_files import world_file
from agent.errors import ConfigError
from agent.method.identify import MapIndex, identify
from agent.models.landmark_map import LandmarkMap
from agent.models.world import World, WorldLandmark, load_world
from agent.offline.calibration_metrics import (
    brier_score,
    confident_wrong,
    expected_calibration_error,
    reliability_bins,
)

PAPER_SUITES = {
    "paper-aibo": [f"aibo_place_{c}" for c in "abc"],
    "paper-sdr4x": [f"sdr4x_{c}" for c in "abcdefghij"],
}
COLOURS = "RGBYMC"
POOL_SIZE = 30


CLASS_COUNTS = (1, 2, 3, 6)


@dataclass(frozen=True)
class Looks:
    """How the landmarks of a suite look (module docstring); the default: each its own id.

    classes: K, every landmark of a random room shows one of K codes (the same K for all rooms),
    drawn uniformly at random; duplicates: each random room of n landmarks shows n codes drawn
    uniformly, with replacement, from n − 1 codes of its own, so at least one code repeats;
    colour_classes: every landmark of a paper suite shows its colour class (`colour_class`).
    """

    classes: int | None = None
    duplicates: bool = False
    colour_classes: bool = False

    @property
    def unique(self) -> bool:
        return self.classes is None and not self.duplicates and not self.colour_classes


#: Suite alike: the random suite's rooms in each of these looks, from unique ids to all alike
#: (the trade-off between telling landmarks apart and the landmarks an answer needs).
ALIKE_LOOKS = (("unique ids", Looks()), ("6 classes", Looks(6)), ("3 classes", Looks(3)), ("2 classes", Looks(2)),
               ("all alike", Looks(1)))


def suite_worlds(suite: str, n_worlds: int = 100, seed: int = 0, looks: Looks = Looks()) -> list[World]:
    """The worlds of a suite (see the module docstring), looking as `looks` says; ConfigError for an
    unknown suite or looks the suite does not have."""
    if (looks.classes is not None or looks.duplicates) and suite != "random":
        raise ConfigError(suite, "", "--classes and --duplicates are for the random suite")
    if looks.colour_classes and suite not in PAPER_SUITES:
        raise ConfigError(suite, "", f"--colour-classes is for the paper suites ({', '.join(PAPER_SUITES)})")
    if looks.classes is not None and looks.duplicates:
        raise ConfigError(suite, "", "--classes and --duplicates are two suites: give one")
    if looks.classes is not None and looks.classes not in CLASS_COUNTS:
        raise ConfigError("--classes", str(looks.classes), f"expected one of {', '.join(map(str, CLASS_COUNTS))}")
    if suite in PAPER_SUITES:
        worlds = [load_world(world_file(name)) for name in PAPER_SUITES[suite]]
        return [showing(w, [colour_class(lm.class_code) for lm in w.landmarks]) for w in worlds] \
            if looks.colour_classes else worlds
    if suite == "random":
        return random_worlds(n_worlds, seed, _class_draw(looks, seed))
    if suite == "overlap":
        return overlap_worlds(n_worlds, seed)
    if suite == "collinear":
        return collinear_worlds(n_worlds, seed)
    folder = Path(suite)
    if folder.is_dir():
        files = sorted(folder.glob("*.yaml"))
        if not files:
            raise ConfigError(suite, "", "no world files (*.yaml) in this folder")
        return [load_world(f) for f in files]
    raise ConfigError(suite, "", "expected paper-aibo, paper-sdr4x, random, overlap, collinear or a folder of "
                                 "world files")


def id_pool(rng: np.random.Generator, size: int = POOL_SIZE) -> list[str]:
    """`size` landmark ids of three different colours."""
    codes = ["".join(p) for p in permutations(COLOURS, 3)]
    return [codes[i] for i in rng.choice(len(codes), size, replace=False)]


def colour_class(code: str) -> str:
    """The colour class of a colour code: its colours in alphabetical order, the order they are
    read in dropped (`RGB` and `GRB` are both `BGR`). What is left of a code when its reading
    order is not trusted; no two landmarks of the paper's worlds share one, so in them every
    landmark stays told apart by its colours, and only the sender no longer vouches for that."""
    return "".join(sorted(code))


#: n landmarks of a new room, a random stream → the class code each shows.
ClassDraw = Callable[[int, np.random.Generator], list[str]]


def _class_draw(looks: Looks, seed: int) -> ClassDraw | None:
    """How a new random room's landmarks get their codes under `looks` (None: each keeps its id)."""
    if looks.classes is not None:
        codes = id_pool(np.random.default_rng([seed, looks.classes]), looks.classes)
        return lambda n, rng: [codes[j] for j in rng.integers(len(codes), size=n)]
    if looks.duplicates:
        def own_codes(n: int, rng: np.random.Generator) -> list[str]:
            codes = id_pool(rng, n - 1)
            return [codes[j] for j in rng.integers(len(codes), size=n)]
        return own_codes
    return None


def showing(world: World, codes: list[str]) -> World:
    """`world` with its landmarks showing `codes` (one each), named `<class>#<k>`, k = 1, 2, ...
    in the world's order among those of that class."""
    seen: Counter[str] = Counter()
    landmarks = []
    for lm, code in zip(world.landmarks, codes, strict=True):
        seen[code] += 1
        landmarks.append(replace(lm, landmark_id=f"{code}#{seen[code]}", class_code=code))
    return replace(world, landmarks=tuple(landmarks))


def random_worlds(n: int, seed: int = 0, draw_classes: ClassDraw | None = None) -> list[World]:
    """n rooms with 6–12 landmarks on their walls; about a third are near-duplicates of an
    earlier room: two landmarks exchanged, or one moved along its wall. draw_classes: the codes a
    new room's landmarks show (from a random stream of their own, so the rooms are laid out as
    without them as long as no near-duplicate looks like an earlier room; None: each its id)."""
    rng = np.random.default_rng(seed)
    class_rng = np.random.default_rng([seed, 1])
    pool = id_pool(rng)
    worlds: list[World] = []
    layouts: set[tuple] = set()
    for i in range(n):
        if worlds and rng.random() < 0.35:
            # A copy of a copy can undo the first change, and landmarks of one class exchanged
            # look as before: a layout that looks like one that exists already is no
            # near-duplicate but the same room, which no visit can tell apart. Draw again.
            while True:
                base = worlds[int(rng.integers(len(worlds)))]
                world = _near_duplicate(base, f"random-{i:04d}", rng)
                if _layout(world) not in layouts:
                    break
        else:
            world = _random_room(f"random-{i:04d}", pool, rng)
            if draw_classes is not None:
                world = showing(world, draw_classes(len(world.landmarks), class_rng))
        worlds.append(world)
        layouts.add(_layout(world))
    return worlds


def _layout(world: World) -> tuple:
    """What the landmarks show and where (cm), as a comparable value."""
    return tuple(sorted((lm.class_code, round(lm.x_m * 100), round(lm.y_m * 100)) for lm in world.landmarks))


def overlap_worlds(n: int, seed: int = 0) -> list[World]:
    """Rooms that share part of their layout, in threes from one random room L of 8–12
    landmarks: L itself (`-large`), the left half of L as a room of its own whose layout is a
    subset of L's (`-small`), and a room with L's walls where about half of L's landmarks stand
    where they stand in L and the others are other beacons elsewhere (`-partial`). n worlds in
    all (the last three may be cut short)."""
    rng = np.random.default_rng(seed)
    pool = id_pool(rng)
    worlds: list[World] = []
    while len(worlds) < n:
        k = len(worlds) // 3
        large = _random_room(f"overlap-{k:03d}-large", pool, rng, min_landmarks=8)
        worlds += [large, _left_half(large, f"overlap-{k:03d}-small"),
                   _partial_copy(large, f"overlap-{k:03d}-partial", pool, rng)]
    return worlds[:n]


#: Posts of a collinear room: how many, the gap between neighbours (m), how far each stands off
#: the row's line to either side (m: a row set up by eye, not ruler-straight; the stored maps'
#: 0.05 m σ, so that the row is a line to the matcher), and the floor beyond the row's ends (m).
ROW_POSTS = (5, 8)
ROW_GAP_M = (0.5, 1.2)
ROW_OFF_LINE_M = 0.05
ROW_END_MARGIN_M = 0.5


def collinear_worlds(n: int, seed: int = 0) -> list[World]:
    """Rooms whose landmarks stand almost on a line along one wall (a row of posts), in pairs: a
    room (`collinear-NNN`) and its reversed-spacing twin (`collinear-NNN-twin`). The row stands
    ROW_OFF_LINE_M from the lower wall, its posts up to that far off its line; every face points
    out of the wall, into the room (+y). The twin's posts stand where the room's stand after a half
    turn about the row's middle, each with the id of the post it came from (the same ids in
    mirrored order, so the same spacings read from the other end), but face out of the wall as
    well: by positions and ids the twin is the room seen after a half turn, and only the facings,
    which that turn would reverse, tell them apart. n worlds in all (the last pair may be cut
    short); both rooms of a pair share their walls and start pose."""
    rng = np.random.default_rng(seed)
    pool = id_pool(rng)
    worlds: list[World] = []
    while len(worlds) < n:
        room = _row_room(f"collinear-{len(worlds) // 2:03d}", pool, rng)
        worlds += [room, _reversed_twin(room)]
    return worlds[:n]


def _row_room(name: str, pool: list[str], rng: np.random.Generator) -> World:
    """A room with a row of posts along its lower wall, centred on x = 0 (see collinear_worlds)."""
    n = int(rng.integers(ROW_POSTS[0], ROW_POSTS[1] + 1))
    ids = [pool[j] for j in rng.choice(len(pool), n, replace=False)]
    x = np.concatenate([[0.0], np.cumsum(rng.uniform(*ROW_GAP_M, n - 1))])
    x -= 0.5 * x[-1]
    w, h = float(x[-1] - x[0]) + 2 * ROW_END_MARGIN_M, float(rng.uniform(2.5, 3.5))
    row_y = -h / 2 + ROW_OFF_LINE_M
    y = row_y + rng.uniform(-ROW_OFF_LINE_M, ROW_OFF_LINE_M, n)
    landmarks = tuple(WorldLandmark(lid, float(px), float(py), math.pi / 2, 0.3)
                      for lid, px, py in zip(ids, x, y, strict=True))
    return World(name, "sdr4x", (-w / 2, -h / 2, w / 2, h / 2), (0.0, 0.0, 0.0), landmarks, (),
                 "a row of posts along one wall")


def _reversed_twin(room: World) -> World:
    """`room` with every post moved by a half turn about the row's middle (x = 0, the row's line),
    keeping its id and its facing (see collinear_worlds)."""
    row_y = room.bounds_m[1] + ROW_OFF_LINE_M
    landmarks = tuple(replace(lm, x_m=-lm.x_m, y_m=2 * row_y - lm.y_m) for lm in reversed(room.landmarks))
    return replace(room, name=f"{room.name}-twin", landmarks=landmarks,
                   description=f"{room.name} with its row's spacings reversed, facing as before")


def _left_half(room: World, name: str) -> World:
    """The part of `room` left of its middle, as a room: its landmarks there, its walls cut."""
    x0, y0, x1, y1 = room.bounds_m
    mid = 0.5 * (x0 + x1)
    kept = tuple(lm for lm in room.landmarks if lm.x_m < mid - 0.2)
    start = (0.5 * (x0 + mid), 0.5 * (y0 + y1), 0.0)
    return World(name, room.robot, (x0, y0, mid, y1), start, kept, (), f"left half of {room.name}")


def _partial_copy(room: World, name: str, pool: list[str], rng: np.random.Generator) -> World:
    """`room` with about half of its landmarks kept in place and the others replaced by beacons it
    does not have, at other places on its walls."""
    n = len(room.landmarks)
    keep = set(rng.choice(n, n // 2, replace=False).tolist())
    others = [lid for lid in pool if lid not in {lm.landmark_id for lm in room.landmarks}]
    new_ids = [others[j] for j in rng.choice(len(others), n - len(keep), replace=False)]
    x0, y0, x1, y1 = room.bounds_m
    perimeter = 2 * ((x1 - x0) + (y1 - y0))
    landmarks = [lm for i, lm in enumerate(room.landmarks) if i in keep]
    landmarks += [_on_wall(lid, float(rng.uniform(0, perimeter)), room.bounds_m) for lid in new_ids]
    return World(name, room.robot, room.bounds_m, room.start_pose, tuple(landmarks), (),
                 f"{room.name} with half of its landmarks replaced")


def _random_room(name: str, pool: list[str], rng: np.random.Generator, min_landmarks: int = 6) -> World:
    w, h = float(rng.uniform(3.0, 6.0)), float(rng.uniform(3.0, 5.0))
    bounds = (-w / 2, -h / 2, w / 2, h / 2)
    n = int(rng.integers(min_landmarks, 13))
    ids = [pool[j] for j in rng.choice(len(pool), n, replace=False)]
    perimeter = 2 * (w + h)
    # Spread positions along the walls with at least 0.4 m between neighbours.
    gaps = rng.uniform(0.4, 1.0, n)
    gaps *= perimeter / gaps.sum()
    along = (np.cumsum(gaps) + rng.uniform(0, perimeter)) % perimeter
    landmarks = tuple(_on_wall(lid, s, bounds) for lid, s in zip(ids, along, strict=True))
    return World(name, "sdr4x", bounds, (0.0, 0.0, 0.0), landmarks, (), "random room")


def _on_wall(lid: str, s: float, bounds: tuple[float, float, float, float]) -> WorldLandmark:
    """The landmark at arc length s along the walls (counter-clockwise from the lower left
    corner), facing into the room."""
    x0, y0, x1, y1 = bounds
    w, h = x1 - x0, y1 - y0
    if s < w:
        return WorldLandmark(lid, x0 + s, y0, math.pi / 2, 0.3)
    if s < w + h:
        return WorldLandmark(lid, x1, y0 + (s - w), math.pi, 0.3)
    if s < 2 * w + h:
        return WorldLandmark(lid, x1 - (s - w - h), y1, -math.pi / 2, 0.3)
    return WorldLandmark(lid, x0, y1 - (s - 2 * w - h), 0.0, 0.3)


def _near_duplicate(base: World, name: str, rng: np.random.Generator) -> World:
    landmarks = list(base.landmarks)
    if rng.random() < 0.5:
        i, j = rng.choice(len(landmarks), 2, replace=False)
        a, b = landmarks[i], landmarks[j]
        landmarks[i] = replace(a, landmark_id=b.landmark_id, class_code=b.class_code)
        landmarks[j] = replace(b, landmark_id=a.landmark_id, class_code=a.class_code)
        how = f"{base.name} with two landmarks exchanged"
    else:
        i = int(rng.integers(len(landmarks)))
        lm = landmarks[i]
        shift = float(rng.choice([-1, 1]) * rng.uniform(0.6, 1.0))
        x0, y0, x1, y1 = base.bounds_m

        def moved(by: float) -> tuple[float, float]:
            dx, dy = -math.sin(lm.facing_rad) * by, math.cos(lm.facing_rad) * by  # along the wall
            return float(np.clip(lm.x_m + dx, x0, x1)), float(np.clip(lm.y_m + dy, y0, y1))

        x, y = moved(shift)
        if math.hypot(x - lm.x_m, y - lm.y_m) < abs(shift) - 0.01:
            x, y = moved(-shift)  # the corner is nearer than the move: the other way along the wall
        landmarks[i] = replace(lm, x_m=x, y_m=y)
        how = f"{base.name} with one landmark moved"
    return World(name, base.robot, base.bounds_m, base.start_pose, tuple(landmarks), (), how)


@dataclass(frozen=True)
class RunScore:
    """One visit, scored. answer: the identified environment's name, or the state.

    gated / applied: observations of known landmarks the map's innovation gate refused /
    applied during the visit (None where not counted); inflated: those of the applied ones that
    passed only after the filter inflated its pose covariance; condition: the group the
    visit belongs to: the robustness suite's odometry condition, or suite alike's look (None
    elsewhere). landmarks_at_first_correct: landmarks mapped at
    the first identification that named the right environment, lasting or not (None if none);
    identifications: how many the agent ran; identify_cpu_ms / identify_cpu_ms_max: their mean /
    longest CPU time, ms (None where not measured). map_landmarks / map_errors: landmarks in the
    visit's final map, and how many of them the true layout does not explain (`map_errors`).
    """

    world: str
    seed: int
    holdout: bool
    state: str
    answer: str
    confidence: float
    correct: bool
    landmarks_at_correct: int | None
    time_to_correct_s: float | None
    score: float | None
    second_score: float | None
    gated: int | None = None
    applied: int | None = None
    condition: str | None = None
    inflated: int | None = None
    landmarks_at_first_correct: int | None = None
    identifications: int | None = None
    identify_cpu_ms: float | None = None
    identify_cpu_ms_max: float | None = None
    map_landmarks: int | None = None
    map_errors: int | None = None


def map_errors(built: LandmarkMap, truth: LandmarkMap) -> int:
    """Landmarks of a visit's map that the world's true layout does not explain: matched against
    it as identification matches (by id, or by class and geometry where the landmarks look alike),
    those left without a partner or paired but disagreeing. A landmark mapped twice (a sighting
    associated to a new instance instead of its own), two merged into one, or one placed where no
    landmark of its class stands each count; so the share of map errors bounds what wrong
    associations did to the map."""
    if len(built) < 3:
        return len(built)
    best = identify(built, MapIndex.from_maps([(0, truth)])).ranking
    if not best or not math.isfinite(best[0].score):
        return len(built)
    return len(built) - best[0].n_matched + len(best[0].outliers)


def summary(runs: list[RunScore]) -> dict:
    """Accuracy, unknown-detection rates, the confusion matrix, the landmarks needed, the time
    per identification (`identify_time`), the gated share and the calibration (`calibration`)
    of a list of scored runs.

    false_accept: held-out runs (the right answer is "unknown") that named an environment;
    false_reject: runs of a stored world that did not name one.
    """
    known = [r for r in runs if not r.holdout]
    held = [r for r in runs if r.holdout]
    confusion: dict[str, Counter] = {}
    for r in known:
        confusion.setdefault(r.world, Counter())[r.answer] += 1
    times = [r.time_to_correct_s for r in known if r.time_to_correct_s is not None]
    lms = [r.landmarks_at_correct for r in known if r.landmarks_at_correct is not None]
    first = [r.landmarks_at_first_correct for r in known if r.landmarks_at_first_correct is not None]
    return {
        "accuracy": _rate([r.correct for r in runs]),
        "accuracy_known": _rate([r.correct for r in known]),
        "false_accept": _rate([r.state == "identified" for r in held]),
        "false_reject": _rate([r.state != "identified" for r in known]),
        "confusion": {world: dict(c) for world, c in sorted(confusion.items())},
        "median_time_to_correct_s": float(np.median(times)) if times else None,
        "median_landmarks_at_correct": float(np.median(lms)) if lms else None,
        "median_landmarks_at_first_correct": float(np.median(first)) if first else None,
        "min_gap": _min_gap(known),
        "operating_points": operating_points(runs),
        **identify_time(runs),
        "map_error_share": _share(sum(r.map_errors for r in runs if r.map_errors is not None),
                                  sum(r.map_landmarks for r in runs if r.map_errors is not None and r.map_landmarks)),
        **gated_share(runs),
        **calibration(runs),
    }


def _share(part: int, whole: int) -> float | None:
    return part / whole if whole else None


def by_condition(runs: list[RunScore]) -> list[dict]:
    """`summary` of each group's runs (odometry condition, look), in the order they first appear."""
    names = list(dict.fromkeys(r.condition for r in runs))
    return [{"condition": name, "runs": sum(r.condition == name for r in runs),
             **summary([r for r in runs if r.condition == name])} for name in names]


def identify_time(runs: list[RunScore]) -> dict:
    """identify_cpu_ms: CPU time per identification, ms, the mean over every identification of
    the runs; identify_cpu_ms_max: the longest one. None when no run measured them."""
    timed = [(r.identifications, r.identify_cpu_ms, r.identify_cpu_ms_max) for r in runs
             if r.identifications and r.identify_cpu_ms is not None and r.identify_cpu_ms_max is not None]
    count = sum(n for n, _, _ in timed)
    return {"identify_cpu_ms": round(sum(n * mean for n, mean, _ in timed) / count, 3) if count else None,
            "identify_cpu_ms_max": max(longest for _, _, longest in timed) if timed else None}


def gated_share(runs: list[RunScore]) -> dict:
    """gated_share: observations of known landmarks the gate refused over all it was asked
    about, pooled over the runs; gated_share_max: the worst run's share; inflated_share: the
    share that passed only after inflating the pose covariance. None when no run counted them."""
    counts = [(r.gated, r.applied) for r in runs if r.gated is not None and r.applied is not None]
    tried = sum(g + a for g, a in counts)
    shares = [g / (g + a) for g, a in counts if g + a]
    inflated = [(r.inflated, r.gated + r.applied) for r in runs
                if r.inflated is not None and r.gated is not None and r.applied is not None]
    inflated_tried = sum(t for _, t in inflated)
    return {"gated_share": round(sum(g for g, _ in counts) / tried, 4) if tried else None,
            "gated_share_max": round(max(shares), 4) if shares else None,
            "inflated_share": round(sum(i for i, _ in inflated) / inflated_tried, 4) if inflated_tried else None}


def calibration(runs: list[RunScore], bins: int = 10) -> dict:
    """Calibration of the final confidences (agent.offline.calibration_metrics), each scored
    as the probability that the answer given with it is right:

    - identified: the answer is the environment named; right when it is the visited world
      (never on a held-out visit, whose world is not in the database);
    - unknown: the answer is "a new place / not identified"; right when the visited world's
      map is not in the database (a held-out visit), wrong otherwise;
    - undefined: no answer was given (too few landmarks to compare), so there is nothing to
      be right about: these runs are excluded from ECE, Brier and confident_wrong and counted
      in calibration_excluded (accuracy counts them as misses on stored worlds).

    For identified and unknown runs this rightness is `RunScore.correct`. Keys: ece (10
    equal-width bins, weighted by count), brier, confident_wrong (wrong with confidence ≥
    0.99), calibrated_runs, calibration_excluded and reliability (the bins).
    """
    scored = [r for r in runs if r.state != "undefined"]
    confidence = [r.confidence for r in scored]
    right = [r.correct for r in scored]
    ece = expected_calibration_error(confidence, right, bins)
    brier = brier_score(confidence, right)
    return {
        "ece": None if ece is None else round(ece, 4),
        "brier": None if brier is None else round(brier, 4),
        "confident_wrong": confident_wrong(confidence, right, 0.99),
        "calibrated_runs": len(scored),
        "calibration_excluded": len(runs) - len(scored),
        "reliability": [{"lo": b.lo, "hi": b.hi, "count": b.count,
                         "mean_confidence": None if b.mean_confidence is None else round(b.mean_confidence, 4),
                         "accuracy": None if b.accuracy is None else round(b.accuracy, 4)}
                        for b in reliability_bins(confidence, right, bins)],
    }


def operating_points(runs: list[RunScore], min_ratio: float = 2.0,
                     thresholds: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0, 4.0, 6.0, 10.0)) -> list[dict]:
    """False accept and false reject had the absolute threshold (max_score) been each of
    `thresholds`, from every run's final best and second-best W (the decision replayed: a run
    names its best map when W ≤ threshold and the second best is at least min_ratio times W)."""
    known = [r for r in runs if not r.holdout]
    held = [r for r in runs if r.holdout]

    def names(r: RunScore, threshold: float) -> bool:
        if r.score is None or r.score > threshold:
            return False
        return r.second_score is None or r.second_score > min_ratio * r.score

    return [{"max_score": th,
             "false_accept": _rate([names(r, th) for r in held]),
             "false_reject": _rate([not (names(r, th) and r.correct) for r in known])}
            for th in thresholds]


def _rate(flags: list[bool]) -> float | None:
    return round(sum(flags) / len(flags), 4) if flags else None


def _min_gap(known: list[RunScore]) -> float | None:
    """Smallest second-best / best error ratio over the correct runs (paper Fig. 7's gap)."""
    gaps = [r.second_score / max(r.score, 1e-12) for r in known
            if r.correct and r.score is not None and r.second_score is not None]
    return round(min(gaps), 2) if gaps else None
