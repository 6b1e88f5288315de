"""The operating point of the decision: the identify parameters `envid calibrate` fits per database.

They are stored in the environment database with what they achieved (false accepts and false
rejects on the simulated visits, for the target false-accept rate), and the agent uses them by
default. A key that the agent's config file sets explicitly wins over the stored value, and the
override is reported.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from agent.method.identify import IdentifyParams

# The identify parameters an operating point sets.
CALIBRATED_KEYS = ("twin_prior", "twin_difference", "temperature", "accept_posterior")


@dataclass(frozen=True)
class OperatingPoint:
    """Fitted parameters (CALIBRATED_KEYS) and the figures of the fit.

    target_fa: the false-accept rate asked for; false_accept, false_reject: the rates reached on
    the simulated visits (visits_own of the database's environments, visits_new of environments
    it lacks, leave-one-out); revision: the database revision the fit was made on (a later
    change to the maps makes it stale); robot: the profile whose noise the visits had;
    twin_priors: ρ_j per environment id (as text); twin_differences: the median δ of each one's
    twin forms; twin_forms: the forms, [δ, weight] pairs (IdentifyParams.twin_forms), which the
    agent uses. An operating point stored before twins had forms lacks them: each map's twin
    difference is then its one form, of weight 1.
    """

    twin_prior: float
    twin_difference: float
    temperature: float
    accept_posterior: float
    target_fa: float
    false_accept: float
    false_reject: float
    visits_own: int
    visits_new: int
    revision: int
    robot: str
    twin_priors: dict[str, float]
    twin_differences: dict[str, float]
    twin_forms: dict[str, list[list[float]]]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> OperatingPoint:
        """ValueError unless `data` holds every field with a plausible value."""
        names = [f.name for f in fields(cls)]
        missing = [n for n in names if n not in data and n != "twin_forms"]
        if missing:
            raise ValueError(f"operating point lacks {', '.join(missing)}")
        values = {n: data[n] for n in names if n in data}
        if "twin_forms" not in values and isinstance(values["twin_differences"], dict):  # stored before forms
            values["twin_forms"] = {k: [[v, 1.0]] for k, v in values["twin_differences"].items()}
        point = cls(**values)
        numbers = [getattr(point, k) for k in (*CALIBRATED_KEYS, "target_fa", "false_accept", "false_reject")]
        if not all(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0 for v in numbers):
            raise ValueError("operating point holds a value that is not a finite number >= 0")
        if not (0.5 <= point.accept_posterior <= 1.0 and 0.0 < point.temperature <= 100.0
                and 0.0 < point.twin_difference < 1.0):
            raise ValueError("operating point outside its ranges")
        if not _is_table(point.twin_priors, lambda v: _is_number(v) and v >= 0):
            raise ValueError("operating point: twin_priors must map environment ids to numbers >= 0")
        if not _is_table(point.twin_differences, lambda v: _is_number(v) and 0 < v < 1):
            raise ValueError("operating point: twin_differences must map environment ids to numbers in (0, 1)")
        if not _is_table(point.twin_forms, _are_twin_forms):
            raise ValueError("operating point: twin_forms must map environment ids to twin forms, "
                             "[difference in (0, 1), weight > 0] pairs whose weights sum to 1")
        return point

    def apply(self, params: IdentifyParams, explicit: Iterable[str] = ()) -> tuple[IdentifyParams, list[str]]:
        """`params` with the calibrated keys set, except those in `explicit` (set by the user's
        config); returns the new parameters and the keys the user's config kept."""
        given = set(explicit)
        kept = [k for k in CALIBRATED_KEYS if k in given]
        chosen: dict[str, Any] = {k: getattr(self, k) for k in CALIBRATED_KEYS if k not in kept}
        # A twin prior or difference set by hand holds for every map alike.
        if "twin_prior" not in kept:
            chosen["twin_priors"] = tuple(sorted((int(k), float(v)) for k, v in self.twin_priors.items()))
        if "twin_difference" not in kept:
            chosen["twin_forms"] = tuple(sorted(
                (int(k), tuple((float(d), float(w)) for d, w in forms)) for k, forms in self.twin_forms.items()))
        return replace(params, **chosen), kept


def _is_number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _is_table(table: object, valid: Callable[[Any], bool]) -> bool:
    """Whether `table` maps environment ids (as text) to values that are `valid`."""
    return isinstance(table, dict) and all(isinstance(k, str) and k.isdigit() and valid(v) for k, v in table.items())


def _are_twin_forms(forms: object) -> bool:
    """Whether `forms` is a non-empty list of [δ in (0, 1), weight > 0] pairs whose weights sum to 1."""
    if not (isinstance(forms, list) and forms and all(isinstance(f, list) and len(f) == 2 for f in forms)):
        return False
    if not all(_is_number(d) and 0 < d < 1 and _is_number(w) and w > 0 for d, w in forms):
        return False
    return abs(sum(w for _, w in forms) - 1.0) <= 1e-9


@dataclass(frozen=True)
class Calibration:
    """Where the decision's parameters come from, for `status` and the start-up log.

    point: the database's operating point (None: not calibrated, the config's values hold);
    stale: the maps changed since the fit; kept: calibrated keys the config file sets itself.
    """

    point: OperatingPoint | None
    stale: bool
    kept: tuple[str, ...]

    def as_dict(self) -> dict[str, Any]:
        if self.point is None:
            return {"calibrated": False}
        p = self.point
        return {"calibrated": True, "stale": self.stale, "config_overrides": list(self.kept),
                "target_fa": p.target_fa, "false_accept": p.false_accept, "false_reject": p.false_reject,
                **{k: getattr(p, k) for k in CALIBRATED_KEYS}}

    def summary(self) -> str:
        """One line: e.g. `calibrated for FA 1 % (FA 0.5 %, FR 2 % on 400 visits)`."""
        if self.point is None:
            return "not calibrated: the config's decision parameters hold (run envid calibrate)"
        p = self.point
        text = (f"calibrated for FA {100 * p.target_fa:g} % (reached FA {100 * p.false_accept:.2g} %, "
                f"FR {100 * p.false_reject:.2g} % on {p.visits_own + p.visits_new} simulated visits)")
        if self.kept:
            text += f"; the config sets {', '.join(self.kept)} itself"
        return text + ("; STALE: the maps changed since, run envid calibrate again" if self.stale else "")


def with_operating_point(params: IdentifyParams, config_keys: Iterable[str], point: OperatingPoint | None,
                         revision: int) -> tuple[IdentifyParams, Calibration]:
    """The identify parameters to use with a database: its operating point over the config's
    values, except the keys the config file sets (`config_keys`: the keys of its identify section)."""
    if point is None:
        return params, Calibration(None, False, ())
    applied, kept = point.apply(params, config_keys)
    return applied, Calibration(point, point.revision != revision, tuple(kept))
