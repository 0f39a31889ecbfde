"""The generated per-message functions give the generic codec's frames, values and errors."""

from __future__ import annotations

import random

import can
import pytest

from dbc import load_database
from dbc.codec import Codec
from dbc.errors import DecodeError, EncodeError

FAST = Codec(load_database())
REF = Codec(load_database(), compiled=False)
NAMES = FAST.message_names


def _signals(rng: random.Random, name: str) -> dict[str, object]:
    """Mostly in range, some just outside, some NaN, a few of the wrong type."""
    out: dict[str, object] = {}
    for s in FAST.signals(name):
        span = s.maximum - s.minimum
        v: object = rng.uniform(s.minimum - 0.02 * span, s.maximum + 0.02 * span)
        u = rng.random()
        if s.integral or u < 0.2:
            v = round(v)  # type: ignore[call-overload]
        elif u < 0.22:
            v = float("nan")
        elif u < 0.23:
            v = "7"
        out[s.name] = v
    if rng.random() < 0.02:
        out.pop(next(iter(out)))
    return out


def _encode(codec: Codec, name: str, sig: dict[str, object], counter: int | None) -> object:
    try:
        m = codec.encode(name, sig, counter)  # type: ignore[arg-type]
    except EncodeError as exc:
        return type(exc).__name__, str(exc)
    return m.arbitration_id, bytes(m.data), m.dlc, m.is_extended_id


def _decode(codec: Codec, msg: can.Message) -> object:
    try:
        d = codec.decode(msg)
    except DecodeError as exc:
        return type(exc).__name__, str(exc)
    return d, [type(v) for v in d.signals.values()]


def test_encode_matches_generic_bytes_and_errors() -> None:
    rng = random.Random(22)
    errors = 0
    for _ in range(4000):
        name = rng.choice(NAMES)
        sig = _signals(rng, name)
        counter = rng.choice([None, rng.randrange(40)])
        got, want = _encode(FAST, name, sig, counter), _encode(REF, name, sig, counter)
        assert got == want, (name, sig)
        errors += isinstance(want[0], str)  # type: ignore[index]
    assert 0 < errors < 4000  # both the good and the refusing paths ran
    assert FAST._by_name["CTRL_DIAG"].next_counter == REF._by_name["CTRL_DIAG"].next_counter


def test_decode_matches_generic_values_types_and_errors() -> None:
    rng = random.Random(7)
    ids = [FAST.frame_id(n) for n in NAMES]
    good = 0
    for _ in range(6000):
        name = rng.choice(NAMES)
        if rng.random() < 0.5:  # a valid frame: random payload, right CRC
            sig = {s.name: (round(rng.uniform(s.minimum, s.maximum)) if s.integral
                            else rng.uniform(s.minimum, s.maximum)) for s in FAST.signals(name)}
            msg = REF.encode(name, sig)
            msg.timestamp = rng.choice([0.0, 12.5])
        else:  # random bytes: mostly bad CRC, sometimes a bad range, length or flag
            n = 8 if rng.random() < 0.9 else rng.randrange(9)
            msg = can.Message(arbitration_id=rng.choice(ids), dlc=n,
                              data=bytes(rng.randrange(256) for _ in range(n)),
                              is_extended_id=rng.random() < 0.03,
                              is_remote_frame=rng.random() < 0.03)
        got, want = _decode(FAST, msg), _decode(REF, msg)
        assert got == want
        good += not isinstance(want[0], str)  # type: ignore[index]
    assert 2000 < good < 6000


def test_garbage_gets_the_generic_error_text() -> None:
    class Odd:
        arbitration_id = FAST.frame_id("PLANT_MG")
        is_extended_id = False

    with pytest.raises(DecodeError) as fast_exc:
        FAST.decode(Odd())  # type: ignore[arg-type]
    with pytest.raises(DecodeError) as ref_exc:
        REF.decode(Odd())  # type: ignore[arg-type]
    assert str(fast_exc.value) == str(ref_exc.value)
