"""Per-message encode/decode functions generated from the DBC once, for the hot path.

The generic loops in :mod:`dbc.codec` walk each message's signal specs for every frame;
here each message gets one straight-line function with its layout (shift, mask, scale,
offset, raw and physical bounds) bound as constants. They compute exactly what the generic
code computes, in the same order with the same objects, so the bytes and values are
identical. They handle only the good case: any frame or signal set the generic code would
refuse (or might treat specially) goes to the generic code, which raises its usual error.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

import can

if TYPE_CHECKING:
    from .codec import Codec, Decoded, _MessageSpec

EncodeFn = Callable[[Mapping[str, Any], "int | None"], can.Message]
DecodeFn = Callable[[can.Message], "Decoded"]


def _encoder_source(spec: _MessageSpec) -> str:
    lines = [
        "def encode(signals, counter):",
        "    if signals.keys() != NAMES:",
        "        return generic(NAME, signals, counter)",
        "    try:",
    ]
    cond = " and ".join(f"lo{i} <= v{i} <= hi{i}" for i in range(len(spec.signals)))
    for i, s in enumerate(spec.signals):
        lines.append(f"        v{i} = signals[{s.name!r}]")
    lines += [
        f"        inside = {cond or 'True'}",
        "    except TypeError:",
        "        inside = False",
        "    if not inside:",
        "        return generic(NAME, signals, counter)",
    ]
    word = ["0"]
    for i, _s in enumerate(spec.signals):
        lines += [
            f"    r{i} = int(round((v{i} - off{i}) / sc{i}))",
            f"    r{i} = rmin{i} if r{i} < rmin{i} else (rmax{i} if r{i} > rmax{i} else r{i})",
        ]
        word.append(f"((r{i} & mask{i}) << start{i})")
    lines += [
        "    c = spec.next_counter if counter is None else counter % 16",
        "    spec.next_counter = (c + 1) % 16",
        f"    data = bytearray(({' | '.join(word)} | (c << 8)).to_bytes(8, 'little'))",
        "    protect(data, IDS, length=8, increment_counter=False)",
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
        "    if (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd",
        "            or msg.dlc != 8 or data is None or len(data) != 8",
        "            or not crc_ok(data, IDS, length=8)):",
        "        return generic(msg)",
        "    word = int.from_bytes(data, 'little')",
    ]
    out = []
    for i, s in enumerate(spec.signals):
        lines.append(f"    r{i} = (word >> start{i}) & mask{i}")
        if s.signed:
            lines.append(f"    if r{i} >> {s.length - 1}:")
            lines.append(f"        r{i} -= {1 << s.length}")
        lines += [
            f"    if r{i} < rmin{i} or r{i} > rmax{i}:",
            "        return generic(msg)",
        ]
        if s.integral:
            lines.append(f"    x{i} = int(r{i} * sc{i} + off{i})")
        else:
            lines += [
                f"    x{i} = r{i} * sc{i} + off{i}",
                f"    x{i} = lo{i} if x{i} < lo{i} else (hi{i} if x{i} > hi{i} else x{i})",
            ]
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


def compile_decoder(spec: _MessageSpec, generic: Callable[[can.Message], Decoded],
                    crc_ok: Callable[..., bool]) -> DecodeFn:
    """``decode(msg)`` for one message; ``generic`` gets every frame it would refuse."""
    from .codec import Decoded
    from .e2e import E2EStatus

    setters = {f"set_{k}": getattr(Decoded, k).__set__ for k in Decoded.__slots__}
    ns = _namespace(spec, generic=generic, crc_ok=crc_ok, new=object.__new__, Decoded=Decoded,
                    OK=E2EStatus.OK, **setters)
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
