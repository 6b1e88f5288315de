"""YAML loading and small validators whose errors name the file, the key and what was expected.

A `Section` wraps one mapping read from `source` at dotted path `prefix`; its getters
check type and range and record which keys were read, so `done()` can reject unknown keys.
"""

from __future__ import annotations

import builtins
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml

from agent.errors import ConfigError

_PACKAGE = Path(__file__).resolve().parent
# In a checkout the configs live beside the package; an installed envid carries them inside it.
CONFIG_DIR = _PACKAGE.parent / "configs" if (_PACKAGE.parent / "configs" / "agent.yaml").exists() \
    else _PACKAGE / "configs"

_MISSING = object()


def world_file(text: str | Path) -> Path:
    """The world file a user names: a path, or the name of a shipped world (configs/worlds/NAME.yaml,
    e.g. `sdr4x_b`). Text with a suffix or naming an existing file is a path; raises ConfigError
    for a bare name that no shipped world has, listing the ones that exist."""
    path = Path(text)
    if path.suffix or path.exists():
        return path
    shipped = CONFIG_DIR / "worlds" / f"{text}.yaml"
    if not shipped.exists():
        names = sorted(p.stem for p in (CONFIG_DIR / "worlds").glob("*.yaml"))
        raise ConfigError(str(text), "", "no such file, and no shipped world of that name "
                          f"(shipped: {', '.join(names)})")
    return shipped

# A text type narrower than str, such as a Literal of the allowed values.
_Text = TypeVar("_Text", bound=str)


_BaseLoader: type[yaml.SafeLoader] = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _Loader(_BaseLoader):  # type: ignore[valid-type,misc]
    """PyYAML's safe loader (libyaml's when present), reading floats as YAML 1.2 does.

    YAML 1.1 needs a dot in a float, so `1e-4` would be text; YAML 1.2 (and every other
    reader) takes it as the number people mean when they write a covariance.
    """


class _Dumper(yaml.SafeDumper):
    """PyYAML's safe dumper that quotes text such as `1e-4`, which `_Loader` reads as a number."""


for _resolving in (_Loader, _Dumper):
    _resolving.add_implicit_resolver(
        "tag:yaml.org,2002:float", re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$"),
        list("-+0123456789."))


def dump_yaml(data: Any, **options: Any) -> str:
    """YAML text of plain data that `parse_yaml` reads back as the same data (yaml.safe_dump's options)."""
    text: str = yaml.dump(data, Dumper=_Dumper, **options)
    return text


def load_yaml(path: str | Path, max_bytes: int | None = None) -> Any:
    """Parse one YAML file; any failure is a ConfigError naming the file.

    max_bytes: refuse a longer file before parsing it (at most max_bytes + 1 bytes are read,
    so neither a huge file nor an endless device is ever held in memory).
    """
    path = Path(path)
    try:
        with path.open("rb") as f:
            data = f.read() if max_bytes is None else f.read(max_bytes + 1)
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read file ({exc.strerror or exc})") from exc
    if max_bytes is not None and len(data) > max_bytes:
        raise ConfigError(str(path), "", f"the file is larger than {max_bytes} bytes, the limit; refused "
                                         "before parsing (limits are described in configs/README.md)")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(str(path), "", "expected UTF-8 text") from exc
    return parse_yaml(text, str(path))


def parse_yaml(text: str, source: str) -> Any:
    """Parse YAML text read from `source`; malformed YAML is a ConfigError naming the source."""
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(source, "", f"malformed YAML{at}: {getattr(exc, 'problem', exc)}") from exc


class Section:
    """Typed, range-checked access to one mapping of a config file."""

    def __init__(self, data: Any, source: str, prefix: str = ""):
        if not isinstance(data, Mapping):
            raise ConfigError(source, prefix or "(top level)", f"expected a mapping, got {_kind(data)}")
        self.data = data
        self.source = source
        self.prefix = prefix
        self._read: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def error(self, name: str, expected: str) -> ConfigError:
        return ConfigError(self.source, self.key(name), expected)

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = _MISSING) -> Any:
        self._read.add(name)
        if name in self.data:
            return self.data[name]
        if default is _MISSING:
            raise self.error(name, "missing; this key is required")
        return default

    def section(self, name: str, default: Any = _MISSING) -> Section:
        return Section(self.raw(name, default), self.source, self.key(name))

    def sections(self, name: str) -> list[Section]:
        items = self.raw(name)
        if not isinstance(items, list):
            raise self.error(name, f"expected a list, got {_kind(items)}")
        return [Section(item, self.source, f"{self.key(name)}[{i}]") for i, item in enumerate(items)]

    def float(
        self, name: str, default: Any = _MISSING, *, min: float | None = None,
        max: float | None = None, positive: bool = False,
    ) -> float:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(name, f"expected a number, got {_kind(value)}")
        value = float(value)
        if value != value or value in (float("inf"), float("-inf")):
            raise self.error(name, "expected a finite number")
        if positive and value <= 0:
            raise self.error(name, f"expected a number > 0, got {value:g}")
        if min is not None and value < min:
            raise self.error(name, f"expected a number >= {min:g}, got {value:g}")
        if max is not None and value > max:
            raise self.error(name, f"expected a number <= {max:g}, got {value:g}")
        return value

    def optional_float(self, name: str, default: builtins.float | None = None, **bounds: Any
                       ) -> builtins.float | None:
        """`float`, or None where the value is null (a limit switched off)."""
        if self.raw(name, default) is None:
            return None
        return self.float(name, default, **bounds)

    def int(self, name: str, default: Any = _MISSING, *, min: int | None = None,
            max: int | None = None) -> int:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, f"expected a whole number, got {_kind(value)}")
        if min is not None and value < min:
            raise self.error(name, f"expected a whole number >= {min}, got {value}")
        if max is not None and value > max:
            raise self.error(name, f"expected a whole number <= {max}, got {value}")
        return value

    def str(self, name: builtins.str, default: Any = _MISSING) -> builtins.str:
        value = self.raw(name, default)
        if not isinstance(value, builtins.str):
            raise self.error(name, f"expected text, got {_kind(value)}")
        return value

    def choice(self, name: builtins.str, choices: Sequence[_Text], default: Any = _MISSING) -> _Text:
        """One of `choices`, typed as they are (a Literal of the allowed values stays one)."""
        value = self.str(name, default)
        for allowed in choices:
            if value == allowed:
                return allowed
        raise self.error(name, f"expected one of {', '.join(choices)}; got {value!r}")

    def bool(self, name: builtins.str, default: Any = _MISSING) -> builtins.bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            raise self.error(name, f"expected true or false, got {_kind(value)}")
        return value

    def floats(self, name: builtins.str, length: builtins.int | None = None, default: Any = _MISSING
               ) -> list[builtins.float]:
        value = self.raw(name, default)
        if not isinstance(value, list) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and v == v for v in value
        ):
            raise self.error(name, f"expected a list of numbers, got {_kind(value)}")
        if length is not None and len(value) != length:
            raise self.error(name, f"expected a list of {length} numbers, got {len(value)}")
        return [float(v) for v in value]

    def done(self) -> None:
        """Reject keys that no getter read (a typo must not be silently ignored)."""
        unknown = sorted(str(k) for k in self.data if k not in self._read)
        if unknown:
            raise ConfigError(self.source, self.key(unknown[0]), "unknown key")


def _kind(value: Any) -> str:
    if value is None:
        return "nothing"
    return {dict: "a mapping", list: "a list", str: f"text {value!r}", bool: f"{value}"}.get(
        type(value), f"{type(value).__name__} {value!r}"
    )
