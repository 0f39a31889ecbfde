"""Per-message encode/decode functions generated from the DBC once, for the hot path.

The generic loops in :mod:`dbc.codec` walk each message's signal specs for every frame;
here each message gets one straight-line function with its layout (shift, mask, scale,
offset, raw and physical bounds) bound as constants. They compute exactly what the generic
code computes, in the same order with the same objects, so the bytes and values are
identical. They handle only the good case: any frame or signal set the generic code would
refuse (or might treat specially) goes to the generic code, which raises its usual error.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

import can

if TYPE_CHECKING:
    from .codec import Codec, Decoded, SignalSpec, _MessageSpec

EncodeFn = Callable[[Mapping[str, Any], "int | None"], can.Message]
DecodeFn = Callable[[can.Message], "Decoded"]


def _encoder_source(spec: _MessageSpec, order: tuple[str, ...] | None = None) -> str:
    """``encode(signals, counter)``; with ``order`` (every payload signal once),
    ``encode_values(a0, a1, ..., counter=None)`` taking the values in that order instead of
    a mapping (the generic code gets them as one when it has to word an error)."""
    if order is None:
        lines = [
            "def encode(signals, counter):",
            "    if signals.keys() != NAMES:",
            "        return generic(NAME, signals, counter)",
            "    try:",
        ]
        lines += [f"        v{i} = signals[{s.name!r}]" for i, s in enumerate(spec.signals)]
        fallback = "generic(NAME, signals, counter)"
    else:
        args = [f"a{j}" for j in range(len(order))]
        lines = [f"def encode_values({', '.join([*args, 'counter=None'])}):", "    try:"]
        lines += [f"        v{i} = a{order.index(s.name)}" for i, s in enumerate(spec.signals)]
        mapping = ", ".join(f"{n!r}: a{j}" for j, n in enumerate(order))
        fallback = f"generic(NAME, {{{mapping}}}, counter)"
    cond = " and ".join(f"lo{i} <= v{i} <= hi{i}" for i in range(len(spec.signals)))
    lines += [
        f"        inside = {cond or 'True'}",
        "    except TypeError:",
        "        inside = False",
        "    if not inside:",
        f"        return {fallback}",
    ]
    word = ["0"]
    for i, s in enumerate(spec.signals):
        if _raw_is_physical(s):
            # (v - 0) / 1 is v as a float, and round() of a value in [min, max] with integer
            # ends stays inside them: no clamp to do, and no mask for a non-negative raw
            # an int is its own round(): the call is left to the other numbers
            lines.append(f"    r{i} = v{i} if v{i}.__class__ is int else int(round(v{i}))")
            word.append(f"(r{i} << start{i})")
            continue
        # v - 0 is v (an int stays an int, -0.0 stays -0.0): an int 0 offset is left out
        moved = f"v{i}" if type(s.offset) is int and s.offset == 0 else f"(v{i} - off{i})"
        lines += [
            f"    r{i} = int(round({moved} / sc{i}))",
            f"    r{i} = rmin{i} if r{i} < rmin{i} else (rmax{i} if r{i} > rmax{i} else r{i})",
        ]
        word.append(f"((r{i} & mask{i}) << start{i})")
    lines += [
        "    c = spec.next_counter if counter is None else counter % 16",
        "    spec.next_counter = (c + 1) % 16",
        # the counter one behind, which protect's own increment (byte 1's low nibble, the
        # rest of the byte kept) brings to c before the CRC: the same bytes as protect(...,
        # increment_counter=False), whose keyword costs more than the CRC itself
        f"    data = bytearray(({' | '.join(word)} | (((c - 1) & 0x0F) << 8))"
        ".to_bytes(8, 'little'))",
        # no length: the whole buffer, the 8 bytes to_bytes made
        "    protect(data, IDS)",
        # positional (timestamp, id, extended, remote, error, channel, dlc, data): the keyword
        # call costs a third more
        "    return Message(0.0, FID, False, False, False, None, 8, data)",
    ]
    return "\n".join(lines) + "\n"


def _decoder_source(spec: _MessageSpec) -> str:
    """``decode(msg)`` -> the :class:`~dbc.codec.Decoded`, filled in slot by slot (the frozen
    dataclass's ``__init__`` sets the same slots through ``object.__setattr__``, at twice the
    cost)."""
    lines = [
        "def decode(msg):",
        "    data = msg.data",
        # crc_ok without a length covers the whole buffer: the 8 bytes just checked
        "    if (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd",
        "            or msg.dlc != 8 or data is None or len(data) != 8",
        "            or not crc_ok(data, IDS)):",
        "        return generic(msg)",
        # '<Q' of 8 bytes is int.from_bytes(data, 'little'), at half the cost
        "    (word,) = unpack_word(data)",
    ]
    out = []
    for i, s in enumerate(spec.signals):
        lines.append(f"    r{i} = (word >> start{i}) & mask{i}")
        if s.signed:
            lines.append(f"    if r{i} >> {s.length - 1}:")
            lines.append(f"        r{i} -= {1 << s.length}")
        if not _whole_field(s):
            lines += [
                f"    if r{i} < rmin{i} or r{i} > rmax{i}:",
                "        return generic(msg)",
            ]
        lines += _value_lines(s, i)
        out.append(f"{s.name!r}: x{i}")
    lines += [
        "    ts = msg.timestamp",
        "    ts = float(ts) if ts else 0.0",
        "    d = new(Decoded)",
        "    set_name(d, NAME)",
        "    set_frame_id(d, FID)",
        f"    set_signals(d, {{{', '.join(out)}}})",
        "    set_counter(d, data[1] & 0x0F)",
        "    set_e2e_status(d, OK)",
        "    set_timestamp(d, ts)",
        "    return d",
    ]
    return "\n".join(lines) + "\n"


def _raw_is_physical(s: SignalSpec) -> bool:
    """Factor int 1, offset int 0, an unsigned field and [min, max] the raw range itself."""
    return (type(s.scale) is int and s.scale == 1 and type(s.offset) is int and s.offset == 0
            and not s.signed and s.minimum == s.raw_min and s.maximum == s.raw_max
            and type(s.minimum) is int and type(s.maximum) is int)


def _whole_field(s: SignalSpec) -> bool:
    """Every raw value the field holds is inside the DBC range: no range check to make."""
    lo, hi = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.signed else (
        0, (1 << s.length) - 1)
    return s.raw_min <= lo and s.raw_max >= hi


def _value_lines(s: SignalSpec, i: int) -> list[str]:
    """``x{i}``, the physical value of raw ``r{i}``, as the generic decode computes it,
    with the steps left out that change nothing for any raw value in the range."""
    unit = s.scale == 1 and s.offset == 0 and type(s.scale) is int and type(s.offset) is int
    if s.integral:
        # int(r * 1 + 0) is r for an int r
        return [f"    x{i} = r{i}"] if unit else [f"    x{i} = int(r{i} * sc{i} + off{i})"]
    # r * sc + 0 is r * sc (no -0.0 with sc > 0: 0 * sc is +0.0)
    plain = type(s.offset) is int and s.offset == 0 and s.scale > 0
    value = f"r{i} * sc{i}" if plain else f"r{i} * sc{i} + off{i}"
    lines = [f"    x{i} = {value}"]
    if not _inside_at_ends(s):
        lines.append(f"    x{i} = lo{i} if x{i} < lo{i} else (hi{i} if x{i} > hi{i} else x{i})")
    return lines


def _inside_at_ends(s: SignalSpec) -> bool:
    """r * sc + off at both raw ends inside [min, max]: then at every raw value between, as
    float multiplication and addition round monotonically, and the clamp never acts."""
    ends = [r * s.scale + s.offset for r in (s.raw_min, s.raw_max)]
    return all(s.minimum <= x <= s.maximum for x in ends)


def _namespace(spec: _MessageSpec, **extra: Any) -> dict[str, Any]:
    ns: dict[str, Any] = {"spec": spec, "NAME": spec.name, "NAMES": spec.signal_names,
                          "IDS": spec.ids, "FID": spec.frame_id, **extra}
    for i, s in enumerate(spec.signals):
        # the spec's own objects (an int offset stays an int): the arithmetic is the generic's
        ns.update({
            f"lo{i}": s.minimum, f"hi{i}": s.maximum, f"off{i}": s.offset, f"sc{i}": s.scale,
            f"rmin{i}": s.raw_min, f"rmax{i}": s.raw_max, f"mask{i}": (1 << s.length) - 1,
            f"start{i}": s.start,
        })
    return ns


def compile_encoder(spec: _MessageSpec, generic: Callable[..., can.Message],
                    protect: Callable[..., Any]) -> EncodeFn:
    ns = _namespace(spec, generic=generic, protect=protect, Message=can.Message)
    exec(compile(_encoder_source(spec), f"<dbc encode {spec.name}>", "exec"), ns)  # noqa: S102
    fn: EncodeFn = ns["encode"]
    return fn


def compile_values_encoder(spec: _MessageSpec, order: tuple[str, ...],
                           generic: Callable[..., can.Message],
                           protect: Callable[..., Any]) -> Callable[..., can.Message]:
    """``encode_values(*values, counter=None)``: the values of ``order``'s signals, in that
    order (every payload signal of the message once)."""
    if sorted(order) != sorted(spec.signal_names):
        raise ValueError(f"{spec.name}: order {order} does not name each payload signal once")
    ns = _namespace(spec, generic=generic, protect=protect, Message=can.Message)
    exec(compile(_encoder_source(spec, order), f"<dbc encode {spec.name}>", "exec"),  # noqa: S102
         ns)
    fn: Callable[..., can.Message] = ns["encode_values"]
    return fn


def compile_decoder(spec: _MessageSpec, generic: Callable[[can.Message], Decoded],
                    crc_ok: Callable[..., bool]) -> DecodeFn:
    """``decode(msg)`` for one message; ``generic`` gets every frame it would refuse."""
    from .codec import Decoded
    from .e2e import E2EStatus

    setters = {f"set_{k}": getattr(Decoded, k).__set__ for k in Decoded.__slots__}
    ns = _namespace(spec, generic=generic, crc_ok=crc_ok, new=object.__new__, Decoded=Decoded,
                    OK=E2EStatus.OK, unpack_word=struct.Struct("<Q").unpack, **setters)
    exec(compile(_decoder_source(spec), f"<dbc decode {spec.name}>", "exec"),  # noqa: S102
         ns)
    fn: DecodeFn = ns["decode"]
    return fn


def compile_codec(codec: Codec, specs: Mapping[str, _MessageSpec]) -> tuple[
        dict[str, EncodeFn], dict[int, DecodeFn]]:
    """Encoders by message name and decoders by frame id, falling back on ``codec``'s
    generic methods."""
    from .codec import e2e_p02_check, e2e_p02_protect

    enc = {n: compile_encoder(s, codec._encode_generic, e2e_p02_protect) for n, s in specs.items()}
    dec = {s.frame_id: compile_decoder(s, codec._decode_generic, e2e_p02_check)
           for s in specs.values()}
    return enc, dec
