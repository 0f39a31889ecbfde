"""Receive-side freshness: E2E sequence, CRC and timeout bookkeeping per message.

opendbc ``CANParser`` style: feed every received frame with the time it arrived, ask
whether the monitored messages are all fresh (``can_valid``), read the latest valid values.
Time is always passed in (``now_s``, any monotonic clock, or simulated time); nothing here
reads a clock.

Rules (docs/can.md):

* A frame is *accepted* when its CRC and DBC ranges are good and its E2E status is OK,
  OK_SOME_LOST or INITIAL. Accepted frames refresh the message; nothing else does.
* Dropped: bad CRC (``crc_errors``), repeated counter (``repeated``), counter jump beyond
  ``max_delta_counter`` (``wrong_sequence``; the receiver resyncs on it), wrong DLC/remote/FD
  (``format_errors``), raw value out of range (``range_errors``). Frames skipped by an
  OK_SOME_LOST jump are added to ``lost``.
* A message is *fresh* while ``now_s - last_rx_s <= timeout_s``; ``timeout_s`` defaults to
  3 x GenMsgCycleTime. Event messages (no cycle time) never time out. The transition to
  stale counts one ``timeouts`` and resyncs the E2E receiver: the first good frame after a
  silence is INITIAL (accepted, whatever its counter) and the message is fresh again at
  once -- unless it repeats the last accepted counter (REPEATED, dropped), so a sender stuck
  on one counter stays stale.
* ``can_valid`` = every monitored message has been accepted at least once (event messages
  excepted) and is fresh.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping

import can

from .codec import Codec, Decoded
from .e2e import COUNTER_MODULO, DEFAULT_MAX_DELTA_COUNTER, E2EReceiver, E2EStatus
from .errors import (
    ConfigError,
    DecodeError,
    E2ECrcError,
    SignalRangeError,
    UnknownMessageError,
)

__all__ = ["TIMEOUT_CYCLES", "MessageTracker", "RxMonitor"]

#: Default timeout in cycle times of the message.
TIMEOUT_CYCLES = 3.0

COUNTER_KEYS = (
    "received", "ok", "initial", "some_lost", "lost", "crc_errors", "repeated",
    "wrong_sequence", "format_errors", "range_errors", "timeouts",
)


class MessageTracker:
    """Freshness and E2E state of one received message."""

    __slots__ = (
        "name", "frame_id", "cycle_time_s", "timeout_s", "receiver", "last_rx_s", "latest",
        "stale_latched", "last_status",
        *COUNTER_KEYS,
    )

    def __init__(
        self,
        name: str,
        frame_id: int,
        cycle_time_s: float | None,
        *,
        timeout_s: float | None = None,
        max_delta_counter: int = DEFAULT_MAX_DELTA_COUNTER,
    ) -> None:
        self.name = name
        self.frame_id = frame_id
        self.cycle_time_s = cycle_time_s
        if timeout_s is None and cycle_time_s:
            timeout_s = TIMEOUT_CYCLES * cycle_time_s
        if timeout_s is not None and not timeout_s > 0:
            raise ConfigError(f"{name}: timeout_s {timeout_s!r} must be > 0")
        self.timeout_s: float | None = timeout_s  #: None: never times out (event message)
        self.receiver = E2EReceiver(max_delta_counter)
        self.last_rx_s: float | None = None  #: time of the last accepted frame
        self.latest: Decoded | None = None  #: last accepted frame
        self.last_status: E2EStatus = E2EStatus.NO_NEW_DATA
        self.stale_latched = False  #: a timeout was counted and not yet recovered
        self.received = 0
        self.ok = 0  #: accepted frames (OK + OK_SOME_LOST + INITIAL)
        self.initial = 0
        self.some_lost = 0  #: accepted frames that followed a gap
        self.lost = 0  #: frames missing in those gaps
        self.crc_errors = 0
        self.repeated = 0
        self.wrong_sequence = 0
        self.format_errors = 0
        self.range_errors = 0
        self.timeouts = 0

    # ------------------------------------------------------------ queries

    def is_fresh(self, now_s: float) -> bool:
        """Accepted at least once and not silent past the timeout (pure, no bookkeeping)."""
        if self.timeout_s is None:
            return True
        last = self.last_rx_s
        return last is not None and now_s - last <= self.timeout_s

    def can_valid(self, now_s: float) -> bool:
        """``is_fresh`` plus bookkeeping: counts the timeout (once) and resyncs the E2E state."""
        fresh = self.is_fresh(now_s)
        if not fresh and self.last_rx_s is not None and not self.stale_latched:
            self.stale_latched = True
            self.timeouts += 1
            self.receiver.resync()
        return fresh

    def age_s(self, now_s: float) -> float | None:
        return None if self.last_rx_s is None else now_s - self.last_rx_s

    def counters(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in COUNTER_KEYS}

    # ------------------------------------------------------------ events

    def on_checked(self, counter: int, now_s: float) -> E2EStatus:
        """A frame passed the codec's checks (CRC, DLC, ranges): judge its counter."""
        self.can_valid(now_s)  # a silence ended by this frame is still a timeout
        return self.judge_counter(counter, now_s)

    def judge_counter(self, counter: int, now_s: float) -> E2EStatus:
        """:meth:`on_checked` once ``can_valid(now_s)`` has run (it is idempotent at one
        ``now_s``: the timeout is counted and the receiver resynced by the first call)."""
        self.received += 1
        status = self.receiver.check(counter)
        self.last_status = status
        if status is E2EStatus.OK:
            self.ok += 1
        elif status is E2EStatus.OK_SOME_LOST:
            self.ok += 1
            self.some_lost += 1
            self.lost += self.receiver.lost_data
        elif status is E2EStatus.INITIAL:
            self.ok += 1
            self.initial += 1
        elif status is E2EStatus.REPEATED:
            self.repeated += 1
            return status
        else:
            self.wrong_sequence += 1
            return status
        self.last_rx_s = now_s
        self.stale_latched = False
        return status

    def on_error(self, exc: DecodeError, now_s: float) -> None:
        """A frame with this id failed the codec's checks."""
        self.received += 1
        self.can_valid(now_s)
        if isinstance(exc, E2ECrcError):
            self.crc_errors += 1
            self.last_status = E2EStatus.WRONG_CRC
        elif isinstance(exc, SignalRangeError):
            self.range_errors += 1
        else:  # DlcError, FrameFormatError, anything else about the frame's shape
            self.format_errors += 1


class RxMonitor:
    """Feed raw frames in, get usable decoded frames out, ask ``can_valid(now_s)``.

    ``message_names`` are the messages this node consumes (others are counted as ignored).
    ``timeout_s``: one value for all, or a mapping name -> seconds (default 3 cycle times).
    ``on_timeout(name, now_s)`` / ``on_recover(name, now_s)``: optional reaction hooks,
    called once per transition (the plant goes to its safe command, the runner raises).
    """

    def __init__(
        self,
        codec: Codec,
        message_names: Iterable[str],
        *,
        timeout_s: float | Mapping[str, float] | None = None,
        max_delta_counter: int = DEFAULT_MAX_DELTA_COUNTER,
        on_timeout: Callable[[str, float], None] | None = None,
        on_recover: Callable[[str, float], None] | None = None,
    ) -> None:
        self.codec = codec
        self.trackers: dict[str, MessageTracker] = {}
        self._by_id: dict[int, MessageTracker] = {}
        for name in message_names:
            if name in self.trackers:
                continue
            frame_id = codec.frame_id(name)  # UnknownMessageError for a typo
            t = timeout_s.get(name) if isinstance(timeout_s, Mapping) else timeout_s
            tr = MessageTracker(
                name, frame_id, codec.cycle_time_s(name),
                timeout_s=t, max_delta_counter=max_delta_counter,
            )
            self.trackers[name] = tr
            self._by_id[frame_id] = tr
        if isinstance(timeout_s, Mapping):
            extra = set(timeout_s) - set(self.trackers)
            if extra:
                raise ConfigError(
                    f"timeout_s names messages not monitored: {', '.join(sorted(extra))}"
                )
        self.on_timeout = on_timeout
        self.on_recover = on_recover
        self.unknown_frames = 0  #: ids not in the DBC (or extended ids)
        self.ignored_frames = 0  #: DBC messages this monitor does not consume
        self.transport_frames = 0  #: XCP frames (the DBC declares them; not this monitor's)
        self._valid: dict[str, bool] = {n: False for n in self.trackers}
        #: frames judged the long way (not in sequence, or not decoded): only those change
        #: the error counts (crc_errors, repeated, wrong_sequence, lost, ...)
        self.long_judged = 0

    # ------------------------------------------------------------ receive

    def feed(self, msg: can.Message, now_s: float) -> Decoded | None:
        """Account one received frame; return it decoded when it is usable, else ``None``.

        Never raises on bad input: every failure is counted instead.
        """
        if msg.is_extended_id or msg.arbitration_id not in self._by_id:
            self._untracked(msg)
            return None
        # decoding first is what feed_checked sees: the decode is pure, it reads no tracker
        try:
            d: Decoded | DecodeError = self.codec.decode(msg)
        except DecodeError as exc:
            d = exc
        return self.feed_checked(msg, now_s, d)

    def feed_checked(
        self, msg: can.Message, now_s: float, checked: Decoded | DecodeError
    ) -> Decoded | None:
        """:meth:`feed` for a frame the caller has already run through ``codec.decode``:
        ``checked`` is what that gave (the frame decoded, or the ``DecodeError`` it raised).
        The decode is pure, so this accounts the frame exactly as :meth:`feed` would."""
        tr = None if msg.is_extended_id else self._by_id.get(msg.arbitration_id)
        if tr is None:
            self._untracked(msg)
            return None
        if type(checked) is Decoded and self._in_sequence(tr, checked.counter, now_s):
            self._take_in_sequence(tr, checked, now_s)
            return checked
        self._transition(tr, now_s)  # notice a silence before this frame ends it
        return self._judge(tr, checked, now_s)

    def accept_in_sequence(
        self, trackers: tuple[MessageTracker, ...], frames: tuple[Decoded, ...], counter: int,
        now_s: float,
    ) -> bool:
        """:meth:`feed_checked` of each of ``frames`` (``frames[i]`` decoded from a standard
        frame of ``trackers[i]``'s id, each tracker once; each frame's counter ``counter``) at
        ``now_s`` when every one of them takes feed_checked's in-sequence path; then True.
        Else nothing is counted (False) and each frame is the caller's to feed the long way."""
        in_sequence = self._in_sequence
        for tr, d in zip(trackers, frames, strict=True):
            if type(d) is not Decoded or d.counter != counter or not in_sequence(tr, counter,
                                                                                 now_s):
                return False
        for tr, d in zip(trackers, frames, strict=True):
            self._take_in_sequence(tr, d, now_s)
        return True

    def _in_sequence(self, tr: MessageTracker, counter: int, now_s: float) -> bool:
        """A decoded frame with E2E ``counter`` is the next of a fresh, valid stream at
        ``now_s``: the E2E check says OK and _transition has nothing to do, so
        :meth:`_take_in_sequence` is all that :meth:`_judge` would do with it."""
        rec = tr.receiver
        lc, last, timeout = rec.last_counter, tr.last_rx_s, tr.timeout_s
        return (lc is not None and not rec.resyncing and counter.__class__ is int
                and (counter - lc) % COUNTER_MODULO == 1
                and (timeout is None or (last is not None and now_s - last <= timeout))
                and self._valid[tr.name])

    @staticmethod
    def _take_in_sequence(tr: MessageTracker, d: Decoded, now_s: float) -> None:
        """Account a frame :meth:`_in_sequence` passed (the hot path: _judge's work on it,
        written out)."""
        tr.received += 1
        rec = tr.receiver
        rec.last_counter = d.counter & 0x0F
        rec.lost_data = 0
        tr.last_status = E2EStatus.OK
        tr.ok += 1
        tr.last_rx_s = now_s
        tr.stale_latched = False
        tr.latest = d

    def _untracked(self, msg: can.Message) -> None:
        """Count a frame without a tracker (ignored, XCP or unknown)."""
        if not msg.is_extended_id and msg.arbitration_id in self.codec.transport_ids:
            self.transport_frames += 1
        elif not msg.is_extended_id and self.codec.name_of(msg.arbitration_id) is not None:
            self.ignored_frames += 1
        else:
            self.unknown_frames += 1

    def _judge(
        self, tr: MessageTracker, d: Decoded | DecodeError, now_s: float
    ) -> Decoded | None:
        self.long_judged += 1
        if isinstance(d, DecodeError):
            tr.on_error(d, now_s)
            self._transition(tr, now_s)
            return None
        # the caller's _transition ran can_valid at this now_s just before
        status = tr.judge_counter(d.counter, now_s)
        if status is not E2EStatus.OK:
            if not status.usable:
                self._transition(tr, now_s)
                return None
            d = Decoded(d.name, d.frame_id, d.signals, d.counter, status, d.timestamp)
        tr.latest = d
        # accepted: fresh at now_s (can_valid has nothing to count), so only a change of
        # the valid flag is news
        if not self._valid[tr.name]:
            self._transition(tr, now_s)
        return d

    def _transition(self, tr: MessageTracker, now_s: float) -> bool:
        valid = tr.can_valid(now_s)
        if valid != self._valid[tr.name]:
            self._valid[tr.name] = valid
            hook = self.on_recover if valid else self.on_timeout
            # the first frame ever is not a "recovery"; a timeout needs a prior frame
            if hook is not None and (valid and tr.timeouts > 0 or not valid):
                hook(tr.name, now_s)
        return valid

    # ------------------------------------------------------------ state

    def can_valid(self, now_s: float) -> bool:
        """All monitored messages accepted and fresh at ``now_s`` (counts timeouts)."""
        ok = True
        for tr in self.trackers.values():
            ok = self._transition(tr, now_s) and ok
        return ok

    def stale(self, now_s: float) -> list[str]:
        """Names of monitored messages that are not fresh at ``now_s``."""
        return [n for n, tr in self.trackers.items() if not self._transition(tr, now_s)]

    def faults(self, now_s: float) -> list[str]:
        """One line per stale message, for a clear error: what, how long, the limit."""
        out = []
        for name in self.stale(now_s):
            tr = self.trackers[name]
            age = tr.age_s(now_s)
            if age is None:
                out.append(f"{name} (0x{tr.frame_id:X}): no valid frame received yet")
            else:
                out.append(
                    f"{name} (0x{tr.frame_id:X}): no valid frame for {age:.3f} s "
                    f"> timeout {tr.timeout_s:.3f} s"
                )
        return out

    def latest(self, name: str) -> Decoded | None:
        """Last accepted frame of ``name`` (kept across a timeout; check ``can_valid``)."""
        try:
            return self.trackers[name].latest
        except KeyError:
            raise UnknownMessageError(name) from None

    def values(self, name: str) -> dict[str, float | int]:
        """Latest valid payload values of ``name`` (empty before the first accepted frame)."""
        d = self.latest(name)
        return {} if d is None else dict(d.signals)

    def counters(self) -> dict[str, dict[str, int]]:
        """Per-message counts plus ``"_bus"`` (unknown / ignored frames), for reports."""
        out = {n: tr.counters() for n, tr in self.trackers.items()}
        out["_bus"] = {"unknown": self.unknown_frames, "ignored": self.ignored_frames}
        if self.transport_frames:
            out["_bus"]["xcp"] = self.transport_frames
        return out
