"""A faster ``__init__`` for the frozen dataclasses the decision makes every step.

A frozen dataclass's generated ``__init__`` stores each field with its own
``object.__setattr__`` call (its class's ``__setattr__`` refuses): for the eight fields of a
:class:`~controller.interface.Memory` that is about a microsecond, and a step of the rule-based
strategy makes five such objects. :func:`fast_init` gives the class an ``__init__`` with the
same signature and defaults that hands the instance its whole ``__dict__`` in one store. The
objects are the same: the same class, fields, ``==``, ``hash``, ``repr``, ``replace`` and
pickling; only a field store that bypasses the class (``object.__setattr__``) still works
as before, on that dict.
"""

from __future__ import annotations

import dataclasses
import keyword
from typing import Any, TypeVar

T = TypeVar("T")


def fast_init(cls: type[T]) -> type[T]:
    """Replace frozen dataclass ``cls``'s ``__init__`` (no slots, ``__post_init__``, default
    factories or keyword-only fields: the ones the replacement would have to reproduce)."""
    params: Any = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen:
        raise TypeError(f"{cls!r}: not a frozen dataclass")
    if "__slots__" in cls.__dict__ or hasattr(cls, "__post_init__"):
        raise TypeError(f"{cls.__name__}: slots or a __post_init__")
    fs = dataclasses.fields(cls)  # type: ignore[arg-type]
    if any(not f.init or f.kw_only or f.default_factory is not dataclasses.MISSING
           or keyword.iskeyword(f.name) or f.name in ("self", "_set", "_defaults")
           for f in fs):
        raise TypeError(f"{cls.__name__}: a field the fast __init__ cannot take")
    args = [f.name if f.default is dataclasses.MISSING else f"{f.name}=_defaults[{i}]"
            for i, f in enumerate(fs)]
    store = ", ".join(f"{f.name!r}: {f.name}" for f in fs)
    source = (f"def __init__(self, {', '.join(args)}):\n"
              f"    _set(self, '__dict__', {{{store}}})\n")
    namespace: dict[str, Any] = {"_set": object.__setattr__,
                                 "_defaults": tuple(f.default for f in fs)}
    exec(compile(source, f"<fast_init {cls.__name__}>", "exec"), namespace)  # noqa: S102 (our own field names, checked above)
    init = namespace["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = cls.__init__.__doc__
    cls.__init__ = init  # type: ignore[method-assign]
    return cls
