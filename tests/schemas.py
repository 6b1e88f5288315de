"""The JSON schemas of docs/schema/, loaded once, and a validation that names what is wrong.

The schemas refer to each other by file name (`common.json#/$defs/estimate`), as a validator
that reads them from the folder resolves them; here every file is registered under its name.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path
from typing import Any

from jsonschema import Draft202012Validator
from referencing import Registry, Resource

SCHEMA_DIR = Path(__file__).resolve().parent.parent / "docs" / "schema"


@cache
def schemas() -> dict[str, dict[str, Any]]:
    """Every schema of the folder by file name."""
    return {p.name: json.loads(p.read_text(encoding="utf-8")) for p in sorted(SCHEMA_DIR.glob("*.json"))}


@cache
def _registry() -> Registry:
    return Registry().with_resources(
        (name, Resource.from_contents(schema)) for name, schema in schemas().items())


def validator(name: str) -> Draft202012Validator:
    return Draft202012Validator(schemas()[f"{name}.json"], registry=_registry())


def check(name: str, data: Any) -> Any:
    """`data` if it is valid against docs/schema/NAME.json; else AssertionError listing every error."""
    errors = sorted(validator(name).iter_errors(data), key=lambda e: list(e.absolute_path))
    assert not errors, f"{name}.json: " + "; ".join(
        f"at /{'/'.join(map(str, e.absolute_path))}: {e.message[:300]}" for e in errors)
    return data
