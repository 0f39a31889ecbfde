"""One controller per session: the runner's check that every controller frame is one ECU's.

The guard sees each frame as it came off the wire, *before* the fault layer
(:mod:`.faults` simulates drops, duplicates and replays inside the runner, after the
wire), so its rules judge what the controller really sent and no injected fault can
trip them. A legitimate controller sends, per session (docs/ecu.md):

* one CTRL_HELLO per BENCH_CONTROL start it received, echoing the start's nonce, so at
  most as many hellos with this session's nonce as the runner sent starts, and none with
  another nonce after the session began: one ECU answers in the order it hears, so its
  start-up hello and its late answers to an earlier session's starts all precede (or, on
  a bus the runner opened afterwards, never reach) the answer that was taken;
* one CTRL_COMMAND and one CTRL_DIAG per PLANT_DEMAND it accepted, and only for a step
  whose demand the plant has sent (a step is asked once; the controller never answers a
  step twice, even for a duplicated or replayed demand).

Every start went out before the first PLANT_DEMAND, and one ECU answers frames in the
order it hears them, so all its hellos of a session come before its first CTRL_COMMAND.

So any of these is a second source, whatever the timing: a hello beyond the count, with
another nonce, or after the session's first command (:class:`SecondControllerError`); a
second CTRL_COMMAND (or CTRL_DIAG) for a step, identical or not, or one for a step not
asked yet (:class:`ForeignFrameError`). The rules read only frame contents and the step the
plant has reached, never the wall clock, so offline and on any bus the same frames give the
same verdict. Frames that do not decode (bad CRC, range, DLC) are the receiver's to count,
not evidence of a second sender.
"""

from __future__ import annotations

from dataclasses import dataclass

import can

from dbc.codec import Codec, Decoded
from dbc.errors import DecodeError

from ..errors import ForeignFrameError, SecondControllerError

STEP_MODULO = 1 << 16
ANSWERS = {"CTRL_COMMAND": "CmdStep", "CTRL_DIAG": "DiagStep"}


@dataclass
class SessionStart:
    """What the handshake knows of the session: its nonce, starts sent, answers heard."""

    nonce: int
    starts: int = 0  #: BENCH_CONTROL starts sent with this nonce
    answers: int = 0  #: CTRL_HELLO heard with this nonce (the one taken included)


class SessionGuard:
    """Raise on the first controller frame that a single legitimate controller cannot send."""

    def __init__(self, codec: Codec, label: str, session: SessionStart | None = None) -> None:
        self._codec = codec
        self._label = label
        self.session = session
        self._hello_id = codec.frame_id("CTRL_HELLO")
        self._ids = {codec.frame_id(n): n for n in ANSWERS}
        self._seen: dict[tuple[str, int], tuple[int, bytes]] = {}
        self._commanded = False  #: the session's first CTRL_COMMAND has been seen

    def observe(
        self, msg: can.Message, step: int, checked: Decoded | DecodeError | None = None
    ) -> None:
        """One frame off the wire while the plant has asked steps up to ``step`` (-1: none).

        ``checked``: what ``codec.decode(msg)`` gave, when the caller has it already."""
        if msg.is_extended_id:
            return
        fid = msg.arbitration_id
        if fid != self._hello_id and fid not in self._ids:
            return
        if checked is None:
            try:
                checked = self._codec.decode(msg)
            except DecodeError:
                return
        if isinstance(checked, DecodeError):
            return
        dec = checked
        if fid == self._hello_id:
            self._hello(int(dec.signals["HelloSessionNonce"]), step)
            return
        name = self._ids[fid]
        self._answer(name, int(dec.signals[ANSWERS[name]]), bytes(msg.data), step)

    def _hello(self, nonce: int, step: int) -> None:
        s = self.session
        if s is None:
            return  # offline: there is no handshake, and no bus a second controller could use
        at = f"on {self._label} ({_when(step)})"
        if nonce != s.nonce:
            raise SecondControllerError(
                f"CTRL_HELLO with session nonce {nonce:02x} during session {s.nonce:02x} {at}: "
                "a second (or restarted) controller is on the bus"
            )
        s.answers += 1
        if self._commanded:
            raise SecondControllerError(
                f"CTRL_HELLO of session {s.nonce:02x} {at}, after the session's first "
                "CTRL_COMMAND: every start went out before the first demand, so one ECU's "
                "answers all come before its first command; a second controller answers"
            )
        if s.answers > s.starts:
            raise SecondControllerError(
                f"{s.answers} CTRL_HELLO answer the {s.starts} BENCH_CONTROL start(s) of "
                f"session {s.nonce:02x} {at}: a second controller answers the same start"
            )

    def _answer(self, name: str, got: int, data: bytes, step: int) -> None:
        if step < 0:
            raise ForeignFrameError(
                f"{name} ({_key(name, got)}) on {self._label} before the plant sent any "
                "step: a second source sends valid frames"
            )
        ahead = (got - step) % STEP_MODULO
        if 0 < ahead < STEP_MODULO // 2:
            raise ForeignFrameError(
                f"{name} for step {step + ahead} ({_key(name, got)}) on {self._label} while "
                f"the plant has asked up to step {step}: a second source sends valid frames"
            )
        k = step - ((step - got) % STEP_MODULO)  # the unwrapped step it answers
        before = self._seen.get((name, got))
        if before is not None and before[0] == k:
            same = "identical" if before[1] == data else (
                f"{before[1].hex(' ')} then {data.hex(' ')}")
            raise ForeignFrameError(
                f"two {name} for step {k} on {self._label} ({same}): a second source "
                "answers the plant"
            )
        self._seen[(name, got)] = (k, data)
        self._commanded = self._commanded or name == "CTRL_COMMAND"


def _key(name: str, got: int) -> str:
    """The signal and value an answer names its step by, for an error line."""
    return f"{ANSWERS[name]} {got}"


def _when(step: int) -> str:
    return "during the handshake" if step < 0 else f"at step {step}"
