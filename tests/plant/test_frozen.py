"""plant.frozen: the fast constructor builds the same frozen dataclass instance as the class."""

from __future__ import annotations

import dataclasses
import math
import pickle

import pytest

from plant.frozen import builder
from plant.model import Demand, Measured, StepRecord
from plant.vehicle import StepLoad


@dataclasses.dataclass(frozen=True, slots=True)
class _Point:
    x: float
    y: float
    tag: str


@pytest.mark.parametrize("cls", [Demand, Measured, StepRecord, StepLoad])
def test_builder_gives_what_the_class_gives(cls: type) -> None:
    # distinct values per field (a NaN and a -0.0 among them) so a swapped field shows
    values = [float(i) + 0.25 for i in range(len(dataclasses.fields(cls)))]
    values[0], values[-1] = math.nan, -0.0
    built, plain = builder(cls)(*values), cls(*values)
    assert type(built) is cls
    assert repr(built) == repr(plain)
    assert dataclasses.astuple(built)[1:-1] == dataclasses.astuple(plain)[1:-1]
    assert math.isnan(dataclasses.astuple(built)[0])
    assert math.copysign(1.0, dataclasses.astuple(built)[-1]) == -1.0


def test_built_instance_is_frozen_hashable_and_pickles() -> None:
    p = builder(_Point)(1.0, 2.0, "a")
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.x = 3.0  # type: ignore[misc]
    assert p == _Point(1.0, 2.0, "a") and hash(p) == hash(_Point(1.0, 2.0, "a"))
    assert pickle.loads(pickle.dumps(p)) == p


def test_builder_takes_exactly_the_fields() -> None:
    with pytest.raises(TypeError):
        builder(_Point)(1.0, 2.0)


@dataclasses.dataclass(frozen=True)
class _NoSlots:
    x: float


@dataclasses.dataclass(slots=True)
class _NotFrozen:
    x: float


@pytest.mark.parametrize("cls", [_NoSlots, _NotFrozen, int])
def test_builder_refuses_what_it_cannot_build(cls: type) -> None:
    with pytest.raises(TypeError):
        builder(cls)
