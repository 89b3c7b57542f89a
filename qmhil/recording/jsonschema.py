"""JSON Schema for recorded messages: small builders for hand-written schemas and a validator for the subset
they use (``type`` incl. type lists, ``properties``, ``required``, ``items``, ``minItems``/``maxItems``,
``minimum``/``maximum``, ``enum``, ``const``). Numbers are nullable everywhere a simulation may diverge: the
recorder writes non-finite floats as ``null`` (JSON has no NaN).
"""

from __future__ import annotations

import math
from typing import Any

__all__ = [
    "NUM",
    "INT",
    "BOOL",
    "STR",
    "vec",
    "vecs",
    "obj",
    "arr",
    "validate",
]

NUM: dict[str, Any] = {"type": ["number", "null"]}
INT: dict[str, Any] = {"type": "integer"}
BOOL: dict[str, Any] = {"type": "boolean"}
STR: dict[str, Any] = {"type": "string"}


def vec(n: int, desc: str = "") -> dict[str, Any]:
    """A fixed-length array of nullable numbers (a 3-vector, a quaternion, ...)."""
    s: dict[str, Any] = {"type": "array", "items": NUM, "minItems": n, "maxItems": n}
    if desc:
        s["description"] = desc
    return s


def vecs(n: int, desc: str = "") -> dict[str, Any]:
    """An array (one per vehicle) of ``n``-vectors."""
    s: dict[str, Any] = {"type": "array", "items": vec(n)}
    if desc:
        s["description"] = desc
    return s


def arr(items: dict[str, Any], desc: str = "") -> dict[str, Any]:
    s: dict[str, Any] = {"type": "array", "items": items}
    if desc:
        s["description"] = desc
    return s


def obj(props: dict[str, dict[str, Any]], title: str = "", desc: str = "",
        required: list[str] | None = None) -> dict[str, Any]:
    """An object schema; every property is required unless ``required`` says otherwise."""
    s: dict[str, Any] = {"type": "object"}
    if title:
        s["title"] = title
    if desc:
        s["description"] = desc
    s["properties"] = props
    s["required"] = list(props) if required is None else required
    return s


def validate(instance: Any, schema: dict[str, Any], path: str = "$") -> list[str]:
    """Errors (``path: problem``) of ``instance`` against ``schema``; empty when it conforms."""
    errors: list[str] = []
    _check(instance, schema, path, errors)
    return errors


# ---------------------------------------------------------------------------------------------- private
def _is(value: Any, t: str) -> bool:
    if t == "null":
        return value is None
    if t == "boolean":
        return isinstance(value, bool)
    if t == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    if t == "number":
        return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if t == "string":
        return isinstance(value, str)
    if t == "array":
        return isinstance(value, list)
    if t == "object":
        return isinstance(value, dict)
    raise ValueError(f"unsupported JSON Schema type {t!r}")


def _check(v: Any, s: dict[str, Any], path: str, errors: list[str]) -> None:
    t = s.get("type")
    if t is not None:
        types = [t] if isinstance(t, str) else list(t)
        if not any(_is(v, x) for x in types):
            errors.append(f"{path}: expected {'|'.join(types)}, got {type(v).__name__} {v!r:.40}")
            return
    if "const" in s and v != s["const"]:
        errors.append(f"{path}: expected {s['const']!r}")
    if "enum" in s and v not in s["enum"]:
        errors.append(f"{path}: expected one of {s['enum']!r}")
    if isinstance(v, int | float) and not isinstance(v, bool):
        if "minimum" in s and v < s["minimum"]:
            errors.append(f"{path}: {v} < minimum {s['minimum']}")
        if "maximum" in s and v > s["maximum"]:
            errors.append(f"{path}: {v} > maximum {s['maximum']}")
    if isinstance(v, dict):
        for key in s.get("required", ()):
            if key not in v:
                errors.append(f"{path}: missing {key!r}")
        props = s.get("properties", {})
        for key, sub in props.items():
            if key in v:
                _check(v[key], sub, f"{path}.{key}", errors)
    if isinstance(v, list):
        if "minItems" in s and len(v) < s["minItems"]:
            errors.append(f"{path}: {len(v)} items < minItems {s['minItems']}")
        if "maxItems" in s and len(v) > s["maxItems"]:
            errors.append(f"{path}: {len(v)} items > maxItems {s['maxItems']}")
        items = s.get("items")
        if isinstance(items, dict):
            for k, x in enumerate(v):
                _check(x, items, f"{path}[{k}]", errors)
