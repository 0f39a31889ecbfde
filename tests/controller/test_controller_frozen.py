"""controller/frozen.py (fast_init): the fast __init__ builds the objects the dataclass's own does
(test_frozen.py is plant.frozen's: the test modules share one namespace)."""

from __future__ import annotations

import copy
import dataclasses
import pickle
from dataclasses import dataclass, field

import pytest

from controller.frozen import fast_init
from controller.interface import Decision, Inputs, Memory
from controller.powerflow import BatteryState
from controller.switch import SwitchResult


@dataclass(frozen=True)
class _Plain:
    a: int
    b: float = 1.5
    c: str = "x"


@fast_init
@dataclass(frozen=True)
class _Fast:
    a: int
    b: float = 1.5
    c: str = "x"


@pytest.mark.parametrize("args, kwargs", [((1,), {}), ((1, 2.5), {}), ((1,), {"c": "y"}),
                                          ((), {"a": 3, "b": -0.0, "c": ""})])
def test_the_same_fields_defaults_and_behaviour(args: tuple, kwargs: dict) -> None:
    ref, got = _Plain(*args, **kwargs), _Fast(*args, **kwargs)
    assert dataclasses.astuple(got) == dataclasses.astuple(ref)
    assert repr(got).replace("_Fast", "_Plain") == repr(ref)
    assert vars(got) == vars(ref) and list(vars(got)) == list(vars(ref))
    assert got == copy.deepcopy(got) and hash(got) == hash(dataclasses.replace(got))
    with pytest.raises(dataclasses.FrozenInstanceError):
        got.a = 2  # type: ignore[misc]


def test_wrong_calls_fail_as_the_dataclass_does() -> None:
    with pytest.raises(TypeError, match="missing 1 required positional argument: 'a'"):
        _Fast()
    with pytest.raises(TypeError, match="unexpected keyword argument 'd'"):
        _Fast(1, d=2)
    with pytest.raises(TypeError, match="multiple values for argument 'a'"):
        _Fast(1, a=2)


def test_the_step_objects_use_it_and_stay_equal_and_picklable() -> None:
    objs = [Inputs(1, 2.0, 3.0, 4.0, 0.5, 300.0, -1.0, True, 2, 1200.0),
            Decision(True, 2, 1500.0, 80.0, reason="rule"), Memory(), Memory(soc_latch=True),
            BatteryState(0.5, 300.0, 0.1, 0.1, 5e4, -5e4), SwitchResult(True, False, "x")]
    for o in objs:
        assert type(o).__init__.__qualname__ == f"{type(o).__qualname__}.__init__"
        assert pickle.loads(pickle.dumps(o)) == o
        assert dataclasses.replace(o) == o
    assert Memory.initial() == Memory(False, 1, 0.0, 0.0, 1_000_000, 1_000_000, False, 0.0)


def test_classes_it_cannot_reproduce_are_refused() -> None:
    @dataclass(frozen=True)
    class Post:
        a: int

        def __post_init__(self) -> None:
            pass

    @dataclass(frozen=True)
    class Factory:
        a: list[int] = field(default_factory=list)

    @dataclass(frozen=True, slots=True)
    class Slots:
        a: int

    @dataclass
    class Mutable:
        a: int

    for cls in (Post, Factory, Slots, Mutable):
        with pytest.raises(TypeError):
            fast_init(cls)
