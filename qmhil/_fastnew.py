"""A fast positional constructor for the frozen dataclasses built at every tick (states and outputs)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["fast_constructor"]

_T = TypeVar("_T")


def fast_constructor(cls: type[_T]) -> Callable[..., _T]:
    """A positional constructor of the frozen dataclass ``cls`` taking every field, for the per-tick outputs:
    it fills the instance's ``__dict__`` directly instead of the dataclass ``__init__``'s per-field
    ``object.__setattr__`` (a third of the cost). The result is the same object (fields, ==, repr, replace).
    Used by the plant, the estimators, the controller and the agent."""
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    if hasattr(cls, "__post_init__") or hasattr(cls, "__slots__"):
        raise TypeError(f"{cls.__name__}: __post_init__/__slots__ not supported")
    body = "".join(f"    d[{name!r}] = {name}\n" for name in names)
    src = f"def new({', '.join(names)}):\n    obj = object_new(cls)\n    d = obj.__dict__\n{body}    return obj\n"
    namespace: dict[str, Any] = {"object_new": object.__new__, "cls": cls}
    exec(src, namespace)  # noqa: S102 - generated from the dataclass's own field names, as dataclasses does
    fn: Callable[..., _T] = namespace["new"]
    return fn
