"""The UTIAS MRCLAM dataset: parsing its text files, and replaying one robot's run into a map.

Files (whitespace separated, `#` headers, CRLF line ends), per dataset folder:
  Barcodes.dat               subject, barcode            (subjects 1–5 robots, 6–20 landmarks)
  Landmark_Groundtruth.dat   subject, x_m, y_m, σx_m, σy_m (motion-capture frame)
  RobotK_Odometry.dat        time_s, v_m_s, ω_rad_s      (commanded forward / angular velocity)
  RobotK_Measurement.dat     time_s, barcode, range_m, bearing_rad
  RobotK_Groundtruth.dat     time_s, x_m, y_m, θ_rad     (some datasets only)

Parsing is pure (text in, typed records out). A line that cannot be used — too few fields,
not a number, NaN, a negative range, a stamp earlier than or equal to the previous one — is
skipped and recorded as a `BadLine` with file and line number; only `read_dataset` touches files.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agent.errors import EnvidError
from agent.method.matching import weighted_procrustes
from agent.method.stochastic_map import ColouredSightingError, MappingParams, StochasticMap
from agent.models.landmark_map import LandmarkMap
from agent.models.robot_profile import MotionNoise
from agent.types import Observation, OdometryDelta

ROBOT_SUBJECTS = range(1, 6)
LANDMARK_SUBJECTS = range(6, 21)


class DatasetError(EnvidError):
    """A dataset folder or one of its required files cannot be used."""


@dataclass(frozen=True)
class BadLine:
    """One skipped input line: file name, 1-based line number, and why."""

    file: str
    line: int
    reason: str


@dataclass(frozen=True, eq=False)
class OdometryLog:
    """Piecewise-constant velocity commands: sample k holds from time_s[k] until time_s[k + 1]."""

    time_s: np.ndarray
    v_m_s: np.ndarray
    w_rad_s: np.ndarray


@dataclass(frozen=True, eq=False)
class MeasurementLog:
    """Range-bearing sightings of barcodes, in time order (several may share a stamp)."""

    time_s: np.ndarray
    barcode: np.ndarray
    range_m: np.ndarray
    bearing_rad: np.ndarray


@dataclass(frozen=True, eq=False)
class PoseLog:
    """Motion-capture robot poses (x_m, y_m, θ_rad) at time_s."""

    time_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    theta_rad: np.ndarray


@dataclass(frozen=True, eq=False)
class RobotRun:
    """One robot's logs from one dataset, with the lines that were skipped."""

    dataset: str
    robot: int
    odometry: OdometryLog
    measurements: MeasurementLog
    groundtruth: PoseLog | None
    bad_lines: tuple[BadLine, ...] = ()
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class Dataset:
    """Dataset-wide tables: subject → barcode, and the landmarks' surveyed positions."""

    name: str
    barcodes: dict[int, int]
    landmark_truth: dict[int, tuple[float, float, float, float]]
    bad_lines: tuple[BadLine, ...] = ()
    notes: tuple[str, ...] = ()

    @property
    def landmark_barcodes(self) -> dict[int, int]:
        """barcode → landmark subject (robots' barcodes excluded)."""
        return {b: s for s, b in self.barcodes.items() if s in LANDMARK_SUBJECTS}

    def truth_map(self, name: str = "") -> LandmarkMap:
        """The surveyed landmark layout, ids = barcode numbers as text, covariances from the σ columns."""
        subjects = [s for s in sorted(self.landmark_truth) if s in self.barcodes]
        ids = tuple(str(self.barcodes[s]) for s in subjects)
        rows = np.array([self.landmark_truth[s] for s in subjects]).reshape(-1, 4)
        covs = np.zeros((len(ids), 2, 2))
        covs[:, 0, 0] = np.maximum(rows[:, 2], 1e-4) ** 2  # σ floor of 0.1 mm: the survey is not exact
        covs[:, 1, 1] = np.maximum(rows[:, 3], 1e-4) ** 2
        meta = {"source": "mrclam-truth", "dataset": self.name}
        return LandmarkMap(ids, rows[:, :2], covs, name or self.name, meta)


# -- pure parsing ------------------------------------------------------------------------------------
def parse_table(text: str, file: str, columns: int) -> tuple[np.ndarray, np.ndarray, list[BadLine]]:
    """Numeric rows (m, columns), their 1-based line numbers (m,), and the skipped lines.

    Extra fields are ignored; fewer fields, text that is not a number, or NaN/inf skip the line.
    """
    rows: list[list[float]] = []
    numbers: list[int] = []
    bad: list[BadLine] = []
    for no, line in enumerate(text.splitlines(), start=1):
        fields = line.split("#", 1)[0].split()
        if not fields:
            continue
        if len(fields) < columns:
            bad.append(BadLine(file, no, f"truncated line ({len(fields)} of {columns} fields)"))
            continue
        try:
            values = [float(f) for f in fields[:columns]]
        except ValueError:
            bad.append(BadLine(file, no, "not a number"))
            continue
        if not all(math.isfinite(v) for v in values):
            bad.append(BadLine(file, no, "NaN or infinite value"))
            continue
        rows.append(values)
        numbers.append(no)
    return np.array(rows, dtype=float).reshape(-1, columns), np.array(numbers, dtype=int), bad


def _keep_increasing(time_s: np.ndarray, lines: np.ndarray, file: str, strict: bool
                     ) -> tuple[np.ndarray, list[BadLine]]:
    """Mask of rows whose stamp continues the time order; earlier (and, if strict, equal) stamps are bad."""
    keep = np.ones(time_s.size, dtype=bool)
    bad = []
    last = -math.inf
    for k, t in enumerate(time_s):
        if t < last or (strict and t == last):
            keep[k] = False
            bad.append(BadLine(file, int(lines[k]), "duplicate stamp" if t == last else "stamp out of order"))
        else:
            last = t
    return keep, bad


def parse_odometry(text: str, file: str = "Odometry.dat") -> tuple[OdometryLog, list[BadLine]]:
    rows, lines, bad = parse_table(text, file, 3)
    keep, bad_t = _keep_increasing(rows[:, 0], lines, file, strict=True)
    rows = rows[keep]
    return OdometryLog(rows[:, 0], rows[:, 1], rows[:, 2]), bad + bad_t


def parse_measurements(text: str, file: str = "Measurement.dat") -> tuple[MeasurementLog, list[BadLine]]:
    """Sightings; several barcodes may share a stamp (one camera frame), the same barcode twice may not."""
    rows, lines, bad = parse_table(text, file, 4)
    keep, bad_t = _keep_increasing(rows[:, 0], lines, file, strict=False)
    seen: set[tuple[float, float]] = set()
    for k in np.flatnonzero(keep):
        t, code, r = rows[k, 0], rows[k, 1], rows[k, 2]
        reason = None
        if r <= 0.0:
            reason = f"range {r:g} m is not positive"
        elif code != int(code):
            reason = f"barcode {code:g} is not a whole number"
        elif (t, code) in seen:
            reason = "duplicate stamp"
        if reason:
            keep[k] = False
            bad_t.append(BadLine(file, int(lines[k]), reason))
        seen.add((t, code))
    rows = rows[keep]
    bad_all = sorted(bad + bad_t, key=lambda b: b.line)
    return MeasurementLog(rows[:, 0], rows[:, 1].astype(int), rows[:, 2], rows[:, 3]), bad_all


def parse_groundtruth(text: str, file: str = "Groundtruth.dat") -> tuple[PoseLog, list[BadLine]]:
    rows, lines, bad = parse_table(text, file, 4)
    keep, bad_t = _keep_increasing(rows[:, 0], lines, file, strict=True)
    rows = rows[keep]
    return PoseLog(rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3]), bad + bad_t


def parse_barcodes(text: str, file: str = "Barcodes.dat") -> tuple[dict[int, int], list[BadLine]]:
    rows, _, bad = parse_table(text, file, 2)
    return {int(s): int(b) for s, b in rows}, bad


def parse_landmark_truth(text: str, file: str = "Landmark_Groundtruth.dat"
                         ) -> tuple[dict[int, tuple[float, float, float, float]], list[BadLine]]:
    rows, _, bad = parse_table(text, file, 5)
    return {int(r[0]): (r[1], r[2], r[3], r[4]) for r in rows}, bad


# -- the thin file-reading layer ---------------------------------------------------------------------
def _read(path: Path, required: bool) -> str | None:
    if not path.exists():
        if required:
            raise DatasetError(f"{path}: missing file")
        return None
    try:
        return path.read_text(encoding="utf-8", errors="strict")
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})") from exc


def _folder(folder: str | Path) -> Path:
    path = Path(folder)
    if not path.is_dir():
        raise DatasetError(f"{path}: no such dataset folder")
    return path


def read_dataset(folder: str | Path) -> Dataset:
    """Barcodes.dat (required) and Landmark_Groundtruth.dat (optional) of one dataset folder."""
    path = _folder(folder)
    barcodes, bad = parse_barcodes(_read(path / "Barcodes.dat", True) or "")
    truth_text = _read(path / "Landmark_Groundtruth.dat", False)
    truth, bad_truth = parse_landmark_truth(truth_text or "")
    notes = () if truth_text is not None else ("Landmark_Groundtruth.dat: missing file, no truth layout",)
    return Dataset(path.name, barcodes, truth, tuple(bad + bad_truth), notes)


def read_robot_run(folder: str | Path, robot: int) -> RobotRun:
    """RobotK_Odometry.dat (required), RobotK_Measurement.dat and RobotK_Groundtruth.dat (optional)."""
    path = _folder(folder)
    stem = f"Robot{robot}"
    odo_name, meas_name = f"{stem}_Odometry.dat", f"{stem}_Measurement.dat"
    gt_name = f"{stem}_Groundtruth.dat"
    odometry, bad = parse_odometry(_read(path / odo_name, True) or "", odo_name)
    notes = []
    meas_text = _read(path / meas_name, False)
    if meas_text is None:
        notes.append(f"{meas_name}: missing file, replaying odometry only")
    measurements, bad_m = parse_measurements(meas_text or "", meas_name)
    gt_text = _read(path / gt_name, False)
    groundtruth, bad_g = parse_groundtruth(gt_text, gt_name) if gt_text is not None else (None, [])
    return RobotRun(path.name, robot, odometry, measurements, groundtruth, tuple(bad + bad_m + bad_g),
                    tuple(notes))


def summarise_bad_lines(bad: tuple[BadLine, ...] | list[BadLine]) -> list[str]:
    """One line per (file, reason): how many lines were skipped, and the first one."""
    groups: dict[tuple[str, str], list[BadLine]] = {}
    for b in bad:
        groups.setdefault((b.file, b.reason.split(" (")[0]), []).append(b)
    return [f"{file}:{items[0].line}: {items[0].reason}; {len(items)} such line(s) skipped"
            for (file, _), items in groups.items()]


# -- odometry integration ----------------------------------------------------------------------------
def dead_reckoning(odometry: OdometryLog, time_s: np.ndarray) -> np.ndarray:
    """Odometric poses (m, 3) at sorted `time_s`, integrating the velocity arcs exactly.

    Sample k's (v, ω) holds on [t_k, t_{k+1}); before the first sample the robot stands still.
    Exact arc over τ: dx = v sin(ωτ)/ω, dy = v (1 − cos(ωτ))/ω in the frame at the arc's start.
    """
    t, v, w = odometry.time_s, odometry.v_m_s, odometry.w_rad_s
    if t.size == 0:
        return np.zeros((time_s.size, 3))
    tau = np.diff(t)
    start = np.zeros((t.size, 3))  # pose at each sample time
    dth = w[:-1] * tau
    dx, dy = _arc(v[:-1], w[:-1], tau)
    th = np.concatenate([[0.0], np.cumsum(dth)])
    c, s = np.cos(th[:-1]), np.sin(th[:-1])
    start[1:, 0] = np.cumsum(c * dx - s * dy)
    start[1:, 1] = np.cumsum(s * dx + c * dy)
    start[:, 2] = th
    k = np.clip(np.searchsorted(t, time_s, side="right") - 1, 0, t.size - 1)
    rest = np.maximum(time_s - t[k], 0.0)
    px, py = _arc(v[k], w[k], rest)
    c, s = np.cos(start[k, 2]), np.sin(start[k, 2])
    return np.column_stack([start[k, 0] + c * px - s * py, start[k, 1] + s * px + c * py,
                            start[k, 2] + w[k] * rest])


def _arc(v: np.ndarray, w: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Displacement (dx, dy) along an arc of speed v, turn rate w, duration tau (series for small ωτ)."""
    a = w * tau
    small = np.abs(a) < 1e-6
    safe = np.where(small, 1.0, a)
    sinc = np.where(small, 1.0 - a * a / 6.0, np.sin(safe) / safe)
    cosc = np.where(small, a / 2.0, (1.0 - np.cos(safe)) / safe)
    d = v * tau
    return d * sinc, d * cosc


def increments(poses: np.ndarray, time_s: np.ndarray) -> list[OdometryDelta]:
    """OdometryDelta between consecutive odometric poses (m, 3), expressed in the earlier pose's frame."""
    d = np.diff(poses, axis=0)
    c, s = np.cos(poses[:-1, 2]), np.sin(poses[:-1, 2])
    dx, dy = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
    dt = np.diff(time_s)
    stamps = np.round(time_s[1:] * 1e6).astype(np.int64)
    return [OdometryDelta(int(st), float(a), float(b), float(g), float(h))
            for st, a, b, g, h in zip(stamps, dx, dy, d[:, 2], dt, strict=True)]


# -- replay --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SightingNoise:
    """Error model of a barcode sighting: white noise plus a slowly varying (coloured) part.

    White: σ_r = range_floor_m + range_per_m · r, σ_b = bearing_rad, independent between sightings
    (each Observation's cov_rb). Coloured: a first-order Gauss–Markov error per landmark of
    stationary σ coloured_range_rel (relative range error) and coloured_bearing_rad, correlations
    exp(−d / range_length_m) and exp(−d / bearing_length_m) between two sightings of one landmark
    whose positions in the robot's frame are d apart; the map estimates it in its
    state (agent/method/stochastic_map.py). coloured_range_rel = coloured_bearing_rad = 0 makes
    the sightings white.

    The defaults are the fit of agent.offline.sighting_fit to Dataset6 (robots 1–5, 15 181
    sightings against motion capture; `envid dataset mrclam-noise DIR`): the relative range
    error's robust σ is 4.07 %, 99 % of its variance coloured with L = 1.33 m; the bearing's
    0.0083 rad, 78 % coloured with L = 2.2 m. The earlier defaults (white only, 7 % and 0.02 rad)
    were inflated by hand for the correlation this model now carries.
    """

    range_floor_m: float = 0.0
    range_per_m: float = 0.0039
    bearing_rad: float = 0.0039
    coloured_range_rel: float = 0.0405
    coloured_bearing_rad: float = 0.0074
    range_length_m: float = 1.33
    bearing_length_m: float = 2.2

    def cov_rb(self, range_m: float) -> np.ndarray:
        """Covariance (2, 2) of the white part of (range_m, bearing_rad) for a sighting at `range_m`."""
        sr = self.range_floor_m + self.range_per_m * range_m
        return np.diag([sr * sr, self.bearing_rad**2])

    def coloured(self) -> ColouredSightingError | None:
        """The coloured part for the map, None when there is none."""
        if self.coloured_range_rel == 0.0 and self.coloured_bearing_rad == 0.0:
            return None
        return ColouredSightingError(self.coloured_range_rel, self.coloured_bearing_rad,
                                     self.range_length_m, self.bearing_length_m)


def new_map(motion_noise: MotionNoise, noise: SightingNoise, params: MappingParams | None = None) -> StochasticMap:
    """An empty stochastic map for sightings with error model `noise`."""
    return StochasticMap(motion_noise, params, noise.coloured())


@dataclass(frozen=True)
class SightingCounts:
    """The sightings in a replayed span: used, and ignored (robots' barcodes, unknown codes, and
    repeated: the same range and bearing as the barcode's previous sighting, a reading sent twice
    and not a new measurement)."""

    used: int
    robots: int
    unknown: int
    repeated: int = 0


@dataclass(frozen=True, eq=False)
class ReplayPlan:
    """A run cut into steps: step k is `deltas[k]` then the sightings `observations.get(k, [])`.

    t_s[k]: seconds of data since the run's first odometry sample at the end of step k.
    """

    deltas: list[OdometryDelta]
    observations: dict[int, list[Observation]]
    t_s: np.ndarray
    counts: SightingCounts


def plan_replay(run: RobotRun, dataset: Dataset, noise: SightingNoise, minutes: float | None = None,
                step_s: float = 0.02) -> ReplayPlan:
    """Cut one robot's run into odometry increments and camera frames.

    The map frame is the robot's odometric pose at its first odometry sample (no ground truth is
    used). Odometry is cut every `step_s` and at every camera frame, so each frame's sightings are
    applied at their own stamp. Landmark ids are the barcode numbers as text.
    """
    odo, meas = run.odometry, run.measurements
    if odo.time_s.size == 0:
        return ReplayPlan([], {}, np.zeros(0), SightingCounts(0, 0, 0))
    t0 = float(odo.time_s[0])
    t_end = float(odo.time_s[-1]) if minutes is None else min(float(odo.time_s[-1]), t0 + 60.0 * minutes)
    in_run = (meas.time_s >= t0) & (meas.time_s <= t_end)
    robot_codes = [b for s, b in dataset.barcodes.items() if s in ROBOT_SUBJECTS]
    is_landmark = np.isin(meas.barcode, list(dataset.landmark_barcodes)) & in_run
    robots = int((np.isin(meas.barcode, robot_codes) & in_run).sum())
    unknown = int(in_run.sum()) - int(is_landmark.sum()) - robots
    repeated = is_landmark & repeated_readings(meas)
    is_landmark &= ~repeated
    counts = SightingCounts(int(is_landmark.sum()), robots, unknown, int(repeated.sum()))
    cuts = np.unique(np.concatenate([np.arange(t0, t_end, step_s), meas.time_s[is_landmark], [t_end]]))
    deltas = increments(dead_reckoning(odo, cuts), cuts)
    sel = np.flatnonzero(is_landmark)
    observations: dict[int, list[Observation]] = {}
    # Step k ends at cuts[k + 1]; a sighting at that stamp belongs to step k.
    for k, step in zip(sel, np.searchsorted(cuts, meas.time_s[sel]) - 1, strict=True):
        r = float(meas.range_m[k])
        observations.setdefault(int(step), []).append(Observation(
            str(int(meas.barcode[k])), r, float(meas.bearing_rad[k]), noise.cov_rb(r),
            round(meas.time_s[k] * 1e6)))
    return ReplayPlan(deltas, observations, cuts[1:] - t0, counts)


def repeated_readings(meas: MeasurementLog) -> np.ndarray:
    """Mask (m,) of sightings with exactly the range and bearing of the same barcode's previous one."""
    last: dict[int, tuple[float, float]] = {}
    out = np.zeros(meas.time_s.size, dtype=bool)
    for k, (code, r, b) in enumerate(zip(meas.barcode.tolist(), meas.range_m.tolist(), meas.bearing_rad.tolist(),
                                         strict=True)):
        out[k] = last.get(code) == (r, b)
        last[code] = (r, b)
    return out


def replay(plan: ReplayPlan, smap: StochasticMap, every_s: float = 15.0) -> Iterator[tuple[float, bool]]:
    """Feed a plan into `smap`; yield (seconds of data, False) every `every_s`, then (end, True)."""
    next_check = every_s
    last = len(plan.deltas) - 1
    for k, delta in enumerate(plan.deltas):
        smap.predict(delta)
        obs = plan.observations.get(k)
        if obs:
            smap.update(obs)
        if plan.t_s[k] >= next_check and k < last:
            yield float(plan.t_s[k]), False
            next_check += every_s
    yield (float(plan.t_s[-1]) if last >= 0 else 0.0), True


# -- evaluation against the surveyed layout ------------------------------------------------------------
@dataclass(frozen=True)
class TruthComparison:
    """A built map aligned onto the surveyed layout (2-D rigid, least squares over the inliers).

    errors_m: id → distance after alignment; far: ids more than `outlier_m` off (excluded from
    the alignment and from mean_error_m); theta_rad, T_m: the alignment (built → truth frame).
    """

    mean_error_m: float
    errors_m: dict[str, float]
    far: tuple[str, ...]
    theta_rad: float
    T_m: tuple[float, float]


def compare_with_truth(built: LandmarkMap, truth: LandmarkMap, outlier_m: float = 1.0
                       ) -> TruthComparison | None:
    """Align `built` onto `truth` (shared ids), dropping the worst pair while it is over `outlier_m`.

    Removing one pair at a time keeps a few grossly wrong landmarks from dragging the alignment
    (which would make good landmarks look wrong too). None with fewer than 3 shared ids.
    """
    index = {lid: j for j, lid in enumerate(truth.ids)}
    ids = [lid for lid in built.ids if lid in index]
    if len(ids) < 3:
        return None
    cur = np.array([built.means_m[built.index_of(lid)] for lid in ids])
    ref = truth.means_m[[index[lid] for lid in ids]]
    inlier = np.ones(len(ids), dtype=bool)
    while True:
        theta, T, _, _ = weighted_procrustes(inlier.astype(float), cur[:, 0], cur[:, 1], ref[:, 0], ref[:, 1])
        c, s = math.cos(float(theta)), math.sin(float(theta))
        aligned = cur @ np.array([[c, s], [-s, c]]) + T
        err = np.hypot(*(aligned - ref).T)
        worst = int(np.argmax(np.where(inlier, err, -1.0)))
        if err[worst] <= outlier_m or inlier.sum() <= 3:
            break
        inlier[worst] = False
    far = tuple(lid for lid, e in zip(ids, err, strict=True) if e > outlier_m)
    good = err[err <= outlier_m]
    return TruthComparison(float(good.mean()) if good.size else math.inf,
                           {lid: float(e) for lid, e in zip(ids, err, strict=True)}, far,
                           float(theta), (float(T[0]), float(T[1])))
