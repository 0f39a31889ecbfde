"""The offline exchange without faults: :class:`~.transport.OfflineTransport`'s steps, less
the machinery that only faults need.

With an empty fault plan every frame arrives with delay 0, so the offline transport's
time-ordered heap pops frames in the order they were pushed (times never decrease along
it): a FIFO queue gives the same order. The fault layer hands every frame through
unchanged and every step's demand goes out intact. Each controller answer is decoded
once and that result is shared by the session guard and the plant's receiver (the
receiver's copy carries the wire timestamp, as its own decode would). Every frame is still
DBC-encoded, copied onto the wire, logged, decoded and checked (CRC, counter, ranges).

``tests/hil_runner/loop/test_offline_fast.py`` runs the same cycles through both
transports and compares the CAN logs, the time series, MPG and SOC byte for byte.
"""

from __future__ import annotations

from collections import deque

import can

from controller.carstate import STATE_MESSAGES
from dbc.codec import Decoded, DecodeError

from .faults import C2P, P2C
from .transport import DIAG_GRACE_S, InProcessTransport, Reply, _Answer, _copy_on_wire

#: one frame on the way: (due time, direction, frame, the controller frame's decode or None)
_Item = tuple[float, str, can.Message, "Decoded | DecodeError | None"]


def _fresh(frame: can.Message) -> bool:
    """A frame the wire copy would not change but for its timestamp: 8 data bytes, no
    channel, no flags the copy drops (then it is what the copy would be, stamped)."""
    return (frame.channel is None and frame.is_rx and frame.data is not None
            and frame.dlc == len(frame.data)
            and not (frame.is_remote_frame or frame.is_error_frame or frame.is_fd
                     or frame.bitrate_switch or frame.error_state_indicator))


class FastOfflineTransport(InProcessTransport):
    """In-process, no fault plan: same frames, same order, same answers as OfflineTransport."""

    def _setup(self) -> None:
        self._queue: deque[_Item] = deque()
        #: the node's batch entry (the C node's: one call into C for a step's frames)
        self._batch = getattr(self._node, "on_messages", None)
        self._state_ids = frozenset(self._codec.frame_id(n) for n in STATE_MESSAGES)

    def _command_queued(self) -> bool:
        cid = self._command_id
        return any(d == C2P and m.arbitration_id == cid for _, d, m, _c in self._queue)

    def exchange(self, step: int, frames: list[can.Message]) -> Reply:
        t0 = step * self._dt_s
        q, log, feed = self._queue, self._log, self.receiver.feed
        if self._batch is not None and not q and self._plain_state(frames):
            self._to_node_at_once(frames, t0, step)
        else:
            for frame in frames:
                q.append((t0 + 0.0, P2C, frame, None))
        ans = _Answer(step)
        end = t0 + self._timeout_s  # every demand goes out intact without faults
        while q and q[0][0] <= end:
            t, direction, frame, checked = q.popleft()
            # the frames are this step's own (fresh from the encoders, held by nobody
            # else): stamping the arrival time on them is the wire copy, without a copy
            if _fresh(frame):
                wire_msg = frame
                wire_msg.timestamp = t
                log.write_plain(wire_msg)
            else:
                wire_msg = _copy_on_wire(frame, t)  # stamped with t
                log.write(wire_msg)
            if direction == P2C:
                self._queue_answers(self._node.on_message(wire_msg, t), t, step)
                continue
            dec = feed(wire_msg, t0, step, previous_diag=True, checked=checked)
            if dec is None:
                continue
            had = ans.command
            settled = ans.take(dec, self._command_queued)
            if had is None and ans.command is not None:
                end = min(end, t + DIAG_GRACE_S)
            if settled:
                break
        log.flush_if_due()  # once a step (write_plain leaves it to the caller)
        return ans.reply(None)  # no delay fault: no simulated round trip

    def _plain_state(self, frames: list[can.Message]) -> bool:
        """Only state messages, each its own wire copy: no frame of them starts or ends a
        session, so the node may take them in one call."""
        ids = self._state_ids
        for f in frames:
            if f.arbitration_id not in ids or f.is_extended_id or not _fresh(f):
                return False
        return True

    def _to_node_at_once(self, frames: list[can.Message], t: float, step: int) -> None:
        """What the loop does with an empty queue and these frames, in one node call: each
        frame stamped and logged in order, then the node's answers queued in order (they
        would have queued behind the last of them anyway)."""
        log = self._log
        for frame in frames:  # each _fresh (_plain_state), so plain in the log too
            frame.timestamp = t
            log.write_plain(frame)
        assert self._batch is not None
        self._queue_answers(self._batch(frames, t), t, step)

    def _queue_answers(self, answers: list[can.Message], t: float, step: int) -> None:
        """The controller's answers: each decoded once (for the session guard and the
        plant's receiver alike) and queued for the plant."""
        decode, guard, q = self._codec.decode, self._guard, self._queue
        decoded: list[Decoded | DecodeError] = []
        for a in answers:
            a.timestamp = t  # as on the wire copy the receiver decodes
            try:
                c: Decoded | DecodeError = decode(a)
            except DecodeError as exc:
                c = exc
            decoded.append(c)
            guard.observe(a, step, c)
        for a, c in zip(answers, decoded, strict=True):
            # the wire copy keeps id, bytes and DLC only: a flagged frame would
            # decode differently there, so the receiver decodes that one itself
            plain = not (a.is_remote_frame or a.is_error_frame or a.is_fd)
            q.append((t + 0.0, C2P, a, c if plain else None))
