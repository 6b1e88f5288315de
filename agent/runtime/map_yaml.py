"""Landmark maps as YAML files (format version 2; version 1 is still read), exact in both directions.

    envid_map: 2          # format version
    name: sdr4x-a
    metadata: {source: world, robot: aibo, created: "2026-01-01T00:00:00Z"}
    landmarks:
      - {id: RGB, mean_m: [x, y], cov_m2: [[sxx, sxy], [sxy, syy]]}
      - {id: "Y#2", class: Y, mean_m: [x, y], cov_m2: [...], facing_rad: f, facing_var_rad2: v}

Version 2 adds, per landmark, the optional `class` (default: the id; written only where it
differs) and the optional facing, `facing_rad` with its variance `facing_var_rad2` (both or
neither; written only where known). The facing is kept in radians and as a variance, as the map
holds it, so that it reads back bit for bit like the position and its covariance. A version-1
file is read exactly as before (the new keys are unknown to it).

Floats are written with Python's shortest exact representation, so a map read back is
bit-identical to the one written; text outside ASCII is written escaped, because the YAML
parser folds some raw line-break characters (U+0085) inside quoted text. Metadata values are
plain data (text, numbers, true/false, null, lists and mappings of those) so that they survive
YAML and the database's JSON alike.
Reading rejects anything else with a ConfigError naming the file, the key (such as
`landmarks[2].cov_m2`) and what was expected, and so it does a file, a landmark count, a
position or a covariance outside the `InputLimits` (agent.models.bounds) it is given; writing
replaces the file atomically.
"""

from __future__ import annotations

import math
import numbers
import os
import stat
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from agent.config_files import Section, dump_yaml, load_yaml, parse_yaml
from agent.errors import ConfigError, MapError
from agent.models.bounds import DEFAULT_LIMITS, InputLimits
from agent.models.landmark_map import LandmarkMap

FORMAT_VERSION = 2
#: The format versions this envid reads.
READ_VERSIONS = (1, 2)


def map_to_data(landmark_map: LandmarkMap) -> dict[str, Any]:
    """The map as plain data (the YAML document's structure; also the CLI's JSON)."""
    try:
        metadata = _plain(dict(landmark_map.metadata), "metadata")
    except _NotPlain as exc:
        raise MapError(f"map {landmark_map.name!r}: {exc}") from exc
    return {
        "envid_map": FORMAT_VERSION,
        "name": landmark_map.name,
        "metadata": metadata,
        "landmarks": [_landmark_data(landmark_map, i) for i in range(len(landmark_map))],
    }


def _landmark_data(landmark_map: LandmarkMap, i: int) -> dict[str, Any]:
    """Landmark i as plain data: class only where it is not the id, facing only where known."""
    lid = landmark_map.ids[i]
    item: dict[str, Any] = {"id": lid}
    if landmark_map.classes[i] != lid:
        item["class"] = landmark_map.classes[i]
    item["mean_m"] = landmark_map.means_m[i].tolist()
    item["cov_m2"] = landmark_map.covs_m2[i].tolist()
    if landmark_map.has_facing[i]:
        item["facing_rad"] = float(landmark_map.facing_rad[i])
        item["facing_var_rad2"] = float(landmark_map.facing_var_rad2[i])
    return item


def map_to_yaml_text(landmark_map: LandmarkMap) -> str:
    """The YAML text of a map: one line per landmark, floats in exact shortest form."""
    data = map_to_data(landmark_map)
    header = {k: data[k] for k in ("envid_map", "name")}
    lines = [
        dump_yaml(header, sort_keys=False, width=math.inf).rstrip("\n"),
        "metadata: " + _flow(data["metadata"]),
        "landmarks:" + ("" if data["landmarks"] else " []"),
    ]
    lines += [f"  - {_flow(item)}" for item in data["landmarks"]]
    return "\n".join(lines) + "\n"


def map_from_yaml_text(text: str, source: str = "<text>", limits: InputLimits = DEFAULT_LIMITS) -> LandmarkMap:
    """Parse YAML text (read from `source`, used in error messages) into a LandmarkMap."""
    return map_from_data(parse_yaml(text, source), source, limits)


def save_map_yaml(landmark_map: LandmarkMap, path: str | Path) -> None:
    """Write the map to `path` atomically: a temporary file in the same folder, fsync, rename."""
    text = map_to_yaml_text(landmark_map)
    path = Path(path)
    folder = path.parent
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot write file ({exc.strerror or exc})") from exc
    try:
        # mkstemp makes the file private (0600); give it the mode of the file it replaces.
        os.chmod(tmp, stat.S_IMODE(path.stat().st_mode) if path.exists() else 0o644)
        with os.fdopen(fd, "w", encoding="utf-8") as out:
            out.write(text)
            out.flush()
            os.fsync(out.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise ConfigError(str(path), "", f"cannot write file ({exc.strerror or exc})") from exc
    fsync_folder(folder)


def load_map_yaml(path: str | Path, limits: InputLimits = DEFAULT_LIMITS) -> LandmarkMap:
    """Read and validate one map file; any fault is a ConfigError naming the file and key.

    A file longer than `limits.max_map_file_bytes` is refused before it is parsed."""
    return map_from_data(load_yaml(path, max_bytes=limits.max_map_file_bytes), str(path), limits)


def map_from_data(data: Any, source: str, limits: InputLimits = DEFAULT_LIMITS) -> LandmarkMap:
    """Validate parsed YAML data (see the module docstring) against `limits` and build the map."""
    top = Section(data, source)
    version = top.int("envid_map")
    if version not in READ_VERSIONS:
        raise top.error("envid_map", f"expected format version {' or '.join(map(str, READ_VERSIONS))}, got "
                        f"{version}" + (" (written by a newer envid)" if version > FORMAT_VERSION else ""))
    name = top.str("name", "")
    try:
        metadata = _plain(top.section("metadata", {}).data, "metadata")
    except _NotPlain as exc:
        raise ConfigError(source, exc.key, exc.expected) from exc
    ids: list[str] = []
    classes: list[str] = []
    means: list[list[float]] = []
    covs: list[list[list[float]]] = []
    facings: list[tuple[float, float]] = []
    first_index: dict[str, int] = {}
    items = top.sections("landmarks")
    if len(items) > limits.max_landmarks_per_map:
        raise top.error("landmarks", f"expected at most {limits.max_landmarks_per_map} landmarks "
                                     f"(limits.max_landmarks_per_map), got {len(items)}")
    for i, item in enumerate(items):
        lid = item.str("id")
        if not lid:
            raise item.error("id", "expected a non-empty id")
        if lid in first_index:
            raise item.error("id", f"expected a unique id; {lid!r} is also landmarks[{first_index[lid]}]")
        first_index[lid] = i
        mean = _numbers(item, "mean_m", (2,), "[x, y]")
        cov = _numbers(item, "cov_m2", (2, 2), "[[sxx, sxy], [sxy, syy]]")
        try:  # the map's own invariants (symmetric positive-definite), checked where the key is known
            LandmarkMap((lid,), np.asarray([mean]), np.asarray([cov]), name)
        except MapError as exc:
            raise item.error("cov_m2", f"expected a symmetric positive-definite matrix ({exc})") from exc
        if version >= 2:
            classes.append(_landmark_class(item, lid))
            facings.append(_facing(item))
        item.done()
        ids.append(lid)
        means.append(mean)
        covs.append(cov)
    top.done()
    means_m, covs_m2 = np.array(means, float).reshape(-1, 2), np.array(covs, float).reshape(-1, 2, 2)
    problem = limits.first_problem(means_m, covs_m2)
    if problem is not None:
        i, field, text = problem
        raise ConfigError(source, f"landmarks[{i}].{field}", text)
    if version == 1:
        return LandmarkMap(tuple(ids), means_m, covs_m2, name, metadata)
    facing = np.array(facings, float).reshape(-1, 2)
    return LandmarkMap(tuple(ids), means_m, covs_m2, name, metadata, tuple(classes), facing[:, 0], facing[:, 1])


def _landmark_class(item: Section, lid: str) -> str:
    """A landmark's `class` (format version 2): non-empty text, the id when absent."""
    landmark_class = item.str("class", lid)
    if not landmark_class:
        raise item.error("class", "expected a non-empty class (leave the key out when the class is the id)")
    return landmark_class


def _facing(item: Section) -> tuple[float, float]:
    """A landmark's (facing_rad, facing_var_rad2) (format version 2): both or neither given; NaN
    for neither (no facing known)."""
    given = [key for key in ("facing_rad", "facing_var_rad2") if item.has(key)]
    if not given:
        return math.nan, math.nan
    if len(given) == 1:
        missing = "facing_var_rad2" if given[0] == "facing_rad" else "facing_rad"
        raise item.error(missing, f"missing; {given[0]} needs it (give both or neither)")
    return item.float("facing_rad"), item.float("facing_var_rad2", positive=True)


def _numbers(item: Section, name: str, shape: tuple[int, ...], form: str) -> Any:
    """A nested list of finite numbers of the given shape, as Python floats."""
    value = item.raw(name)

    def convert(v: Any, dims: tuple[int, ...]) -> Any:
        if not dims:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise item.error(name, f"expected {form} of finite numbers, got {v!r} inside")
            return float(v)
        if not isinstance(v, list) or len(v) != dims[0]:
            raise item.error(name, f"expected {form} of finite numbers (shape {shape}), got {v!r}")
        return [convert(x, dims[1:]) for x in v]

    return convert(value, shape)


class _NotPlain(Exception):
    def __init__(self, key: str, expected: str):
        super().__init__(f"{key}: {expected}")
        self.key = key
        self.expected = expected


def _plain(value: Any, key: str) -> Any:
    """`value` as plain data (dict, list, str, int, finite float, bool, None); else _NotPlain."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        if not math.isfinite(value):
            raise _NotPlain(key, "expected a finite number")
        return float(value)
    if isinstance(value, Mapping):
        if not all(isinstance(k, str) for k in value):
            raise _NotPlain(key, "expected a mapping with text keys")
        return {k: _plain(v, f"{key}.{k}") for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v, f"{key}[{i}]") for i, v in enumerate(value)]
    raise _NotPlain(key, "expected text, a number, true/false, null, a list or a mapping; got "
                         f"{type(value).__name__} {value!r} (quote dates and times)")


def _flow(data: Any) -> str:
    """One-line YAML flow form of plain data."""
    return dump_yaml(data, default_flow_style=True, sort_keys=False, width=math.inf).rstrip("\n")


def fsync_folder(folder: Path) -> None:
    """Make the rename itself durable (POSIX folders can be fsynced; elsewhere skip)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
