"""A fast positional constructor for the frozen, slotted dataclasses the step loop makes.

A frozen dataclass's ``__init__`` stores each field through ``object.__setattr__`` (its own
``__setattr__`` refuses): for the 34 fields of a step record that is about 4 us a step, the
largest single item of ``Plant.step``. :func:`builder` gives a class that lays out the same
slots, stores them as plain attribute writes and then turns the instance into ``cls``:
CPython allows that ``__class__`` assignment between two classes with identical slots. The
result is an ordinary instance of ``cls`` (frozen, ``fields``/``astuple``/``==``/``hash`` as
ever) holding exactly the values given, built about 5x faster.
"""

from __future__ import annotations

import keyword
from collections.abc import Callable
from dataclasses import fields, is_dataclass
from typing import Any, TypeVar

T = TypeVar("T")


def builder(cls: type[T]) -> Callable[..., T]:
    """``cls(*values)`` for a frozen slotted dataclass without defaults or ``__post_init__``,
    taking every field positionally in declaration order."""
    if not (isinstance(cls, type) and is_dataclass(cls)):
        raise TypeError(f"{cls!r}: not a dataclass")
    names = tuple(f.name for f in fields(cls))
    params: Any = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen or getattr(cls, "__slots__", None) != names:
        raise TypeError(f"{cls.__name__}: needs frozen=True, slots=True")
    if hasattr(cls, "__post_init__") or any(n in ("self", "cls") or keyword.iskeyword(n)
                                            for n in names):
        raise TypeError(f"{cls.__name__}: a __post_init__ or a field name the builder cannot take")
    stores = "".join(f"    self.{n} = {n}\n" for n in names)
    source = f"def __init__(self, {', '.join(names)}):\n{stores}    self.__class__ = cls\n"
    namespace: dict[str, Any] = {"cls": cls}
    exec(source, namespace)  # noqa: S102 (field names of our own dataclass, checked above)
    return type(f"_{cls.__name__}Builder", (), {"__slots__": names,
                                                "__init__": namespace["__init__"]})
