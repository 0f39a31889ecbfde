"""The generated per-message functions give the generic codec's frames, values and errors."""

from __future__ import annotations

import itertools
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


def _frame(name: str, raws: dict[str, int]) -> can.Message:
    """A frame with these raw values (the others at their raw minimum) and a good CRC."""
    from e2e.p02 import e2e_p02_protect

    word = 0
    for s in REF.signals(name):
        word |= (raws.get(s.name, s.raw_min) & ((1 << s.length) - 1)) << s.start
    data = bytearray((word | (5 << 8)).to_bytes(8, "little"))
    e2e_p02_protect(data, REF.data_id_list(name), length=8, increment_counter=False)
    return can.Message(arbitration_id=REF.frame_id(name), data=data, is_extended_id=False)


def test_decode_matches_generic_across_every_field() -> None:
    """The range checks and clamps the generated decoders leave out: each signal swept over
    its whole field (both range edges, the field's ends, a stride between) decodes as the
    generic code decodes it, or fails with its error."""
    refused = 0
    for name in NAMES:
        for s in REF.signals(name):
            lo, hi = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.signed else (
                0, (1 << s.length) - 1)
            edges = {lo, hi, s.raw_min - 1, s.raw_min, s.raw_min + 1, s.raw_max - 1,
                     s.raw_max, s.raw_max + 1}
            for r in sorted({*range(lo, hi + 1, max(1, (hi - lo) // 509)), *edges}):
                if lo <= r <= hi:
                    msg = _frame(name, {s.name: r})
                    got, want = _decode(FAST, msg), _decode(REF, msg)
                    assert got == want, (name, s.name, r)
                    refused += isinstance(want[0], str)  # type: ignore[index]
    assert refused > 0


def test_values_encoder_matches_encode() -> None:
    rng = random.Random(5)
    # codecs of its own: the transmit counters start at 0 in both
    fast_codec, ref_codec = Codec(load_database()), Codec(load_database(), compiled=False)
    for name in NAMES:
        order = tuple(reversed([s.name for s in FAST.signals(name)]))
        fast = fast_codec.values_encoder(name, order)
        ref = ref_codec.values_encoder(name, order)
        for _ in range(300):
            sig = _signals(rng, name)
            if sig.keys() != set(order):
                continue
            counter = rng.choice([None, rng.randrange(40)])
            values = [sig[n] for n in order]
            got = _call(lambda: fast(*values, counter=counter))  # noqa: B023
            assert got == _call(lambda: ref(*values, counter=counter))  # noqa: B023
            if counter is not None:
                assert got == _encode(REF, name, sig, counter)
    counters = [c._by_name["CTRL_COMMAND"].next_counter for c in (fast_codec, ref_codec)]
    assert counters[0] == counters[1] != 0
    with pytest.raises(ValueError, match="each payload signal once"):
        FAST.values_encoder("CTRL_DIAG", ("StrategyId", "StrategyId"))


def _call(fn: object) -> object:
    try:
        m = fn()  # type: ignore[operator]
    except EncodeError as exc:
        return type(exc).__name__, str(exc)
    return m.arbitration_id, bytes(m.data), m.dlc, m.is_extended_id


def test_encode_of_other_number_types_matches_generic() -> None:
    """The unit-factor fields skip the generic arithmetic: numpy, bool, Fraction, -0.0 and
    half-way values still give the generic bytes."""
    from fractions import Fraction

    import numpy as np

    values = [np.int64(5), np.float64(4.5), np.float32(2.5), True, Fraction(7, 2), -0.0, 3.5,
              254.5, 0.49999999999999994]
    fast_codec, ref_codec = Codec(load_database()), Codec(load_database(), compiled=False)
    for v in values:
        sig = {"StrategyId": 1, "DiagStep": v, "ExecTime": v, "OverrunCount": v,
               "FaultFlags": v}
        want = _encode(ref_codec, "CTRL_DIAG", sig, 3)  # type: ignore[arg-type]
        assert _encode(fast_codec, "CTRL_DIAG", sig, 3) == want, v  # type: ignore[arg-type]


def test_scaled_fields_of_other_number_types_match_generic() -> None:
    """A factor with an int 0 offset skips the subtraction: numpy, bool, Fraction, -0.0 and
    ints still give the generic bytes (and the values encoder's too)."""
    from fractions import Fraction

    import numpy as np

    values = [np.float32(12.3), np.float32(-3.3), np.float64(-0.0), np.int16(7), np.int16(-9),
              False, True, Fraction(201, 4), Fraction(-7, 3), -0.0, 0, 399, 12.375, -150.025,
              7999.875]
    fast_codec, ref_codec = Codec(load_database()), Codec(load_database(), compiled=False)
    order = ("EngineOnReq", "ModeReq", "CmdStep", "EngSpeedReq", "EngTorqueReq")
    fast = fast_codec.values_encoder("CTRL_COMMAND", order)
    encoded = 0
    for v, field in itertools.product(values, ("EngSpeedReq", "EngTorqueReq")):
        sig = {"EngineOnReq": 1, "ModeReq": 2, "CmdStep": 9, "EngSpeedReq": 100.0,
               "EngTorqueReq": 1.0, field: v}
        want = _encode(ref_codec, "CTRL_COMMAND", sig, 3)  # type: ignore[arg-type]
        assert _encode(fast_codec, "CTRL_COMMAND", sig, 3) == want, v  # type: ignore[arg-type]
        assert _call(lambda: fast(*[sig[n] for n in order], counter=3)) == want  # noqa: B023
        encoded += not isinstance(want[0], str)  # type: ignore[index]
    assert encoded >= 2 * len(values) - 6  # only the negative speeds are refused
