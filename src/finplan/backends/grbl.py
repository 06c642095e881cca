"""Streaming G-code to a grbl-compatible controller with the character-counting protocol.

grbl keeps a 128-byte serial receive buffer.  The sender counts the bytes of
every line sent and not yet answered; it sends the next line only if it fits
in what is left, and frees a line's bytes when its answer (``ok`` or
``error:N``) comes back (grbl's ``stream.py``, "aggressive" mode).  The buffer
stays full, so the planner never starves, and nothing overflows.  At most
127 bytes (:data:`INFLIGHT_MAX_BYTES`) are unanswered: grbl 1.1's ring holds
128, but grbl 0.9's and several ports' 128-slot rings hold 127, and an
overflow drops a byte of a line silently (``X12.5`` becomes ``X1.5``); one
byte less costs nothing measurable.

* ``error:N`` or ``ALARM:N``: nothing more is sent; a feed hold ``!`` stops
  the motion under control, then a soft reset (``Ctrl-X``) discards what the
  controller had buffered (grbl keeps running the lines after an error).
* Ctrl-C while streaming, or a stop request (``stop``: a timeout, SIGTERM, set
  from another thread by :func:`finplan.campaign.single.run_recipe`): feed
  hold ``!`` at once, then, once the motion has stopped (``Hold:0``, at most
  ``hold_wait_s``), a soft reset (``Ctrl-X``) that drops the buffered lines and
  stops the spindle; then the interrupt goes on, or :class:`StreamStopped`.
* An operator's feed hold (state ``Hold``) or an open door (``Door``) is not a
  lost controller: the sender waits for the cycle start, telling ``on_message``.
* Every line sent (``>``) and every answer (``<``) goes to the log, with time.

Ports: ``tcp://host:port`` (a grbl behind a network bridge, or the emulator of
the tests), anything else is a serial device opened with pyserial (extra
``finplan[serial]``) at 115200 baud.
"""

from __future__ import annotations

import re
import socket
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Protocol

from ..errors import BackendError, InputError

__all__ = ["RX_BUFFER_BYTES", "INFLIGHT_MAX_BYTES", "LINE_MAX_CHARS", "StreamStopped", "Transport", "TcpTransport",
           "SerialTransport", "open_transport",
           "prepare_program", "check_grbl", "ProgramLine", "StreamResult", "GrblError", "stream_program",
           "stream_text", "ERRORS", "ALARMS"]

#: grbl's serial receive buffer [bytes]
RX_BUFFER_BYTES = 128
#: the most bytes the sender leaves unanswered [bytes]: one less than the buffer (a 128-slot ring holds 127)
INFLIGHT_MAX_BYTES = RX_BUFFER_BYTES - 1
from ..program.gcode import LINE_MAX_CHARS  # grbl's line buffer: 80 characters, the newline included

ERRORS = {
    1: "G-code words consist of a letter and a value; letter was not found",
    2: "numeric value format is not valid or missing an expected value",
    3: "grbl '$' system command was not recognized or supported",
    9: "G-code locked out during alarm or jog state",
    15: "jog target exceeds machine travel",
    20: "unsupported or invalid G-code command found in block",
    21: "more than one G-code command from the same modal group found in block",
    22: "feed rate has not yet been set or is undefined",
    24: "two G-code commands that both require the use of the XYZ axis words were detected in the block",
    25: "a G-code word was repeated in the block",
    33: "the motion command has an invalid target",
}
ALARMS = {
    1: "hard limit triggered", 2: "soft limit: target exceeds machine travel", 3: "reset while in motion",
    4: "probe fail", 5: "probe fail", 6: "homing fail: reset during homing", 7: "homing fail: door opened",
    8: "homing fail: pull-off failed", 9: "homing fail: limit switch not found",
}


class GrblError(BackendError):
    """The controller answered ``error:N`` or ``ALARM:N``, stopped answering, or reset."""


class StreamStopped(GrblError):
    """Streaming stopped on request (``stop``: a timeout, SIGTERM, Ctrl-C elsewhere); feed hold and reset sent."""


class _StopNow(Exception):
    """The stop request was seen (internal: turned into the feed hold and :class:`StreamStopped`)."""


class Transport(Protocol):
    """A byte pipe to the controller."""

    def write(self, data: bytes) -> None: ...

    def read(self, timeout_s: float) -> bytes: ...

    def close(self) -> None: ...


class TcpTransport:
    """``tcp://host:port``."""

    def __init__(self, host: str, port: int, connect_timeout_s: float = 5.0) -> None:
        try:
            self.sock = socket.create_connection((host, port), timeout=connect_timeout_s)
        except OSError as exc:
            raise BackendError(f"--port tcp://{host}:{port}: cannot connect ({exc.strerror or exc})") from None
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def write(self, data: bytes) -> None:
        try:
            self.sock.sendall(data)
        except OSError as exc:
            raise GrblError(f"connection to the controller lost while sending ({exc.strerror or exc})") from None

    def read(self, timeout_s: float) -> bytes:
        self.sock.settimeout(max(timeout_s, 1e-3))
        try:
            data = self.sock.recv(4096)
        except socket.timeout:
            return b""
        except OSError as exc:
            raise GrblError(f"connection to the controller lost ({exc.strerror or exc})") from None
        if not data:
            raise GrblError("the controller closed the connection")
        return data

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:  # pragma: no cover
            pass


class SerialTransport:
    """A serial device through pyserial."""

    def __init__(self, device: str, baud: int = 115200) -> None:
        try:
            import serial
        except ImportError:
            raise InputError(f"--port {device}: streaming to a serial device needs pyserial: "
                             f"pip install 'finplan[serial]'") from None
        try:
            self.ser = serial.serial_for_url(device, baudrate=baud, timeout=0.1, write_timeout=10)
        except (serial.SerialException, ValueError) as exc:
            raise BackendError(f"--port {device}: cannot open the serial device ({exc})") from None

    def write(self, data: bytes) -> None:
        self.ser.write(data)
        self.ser.flush()

    def read(self, timeout_s: float) -> bytes:
        self.ser.timeout = max(timeout_s, 1e-3)
        first = self.ser.read(1)
        return first + (self.ser.read(self.ser.in_waiting) if first and self.ser.in_waiting else b"")

    def close(self) -> None:
        self.ser.close()


def open_transport(port: str, baud: int = 115200) -> Transport:
    """``tcp://host:port`` or a serial device."""
    if port.startswith("tcp://"):
        m = re.fullmatch(r"tcp://\[?([^\]]+?)\]?:(\d+)", port)
        if not m:
            raise InputError(f"--port {port}: expected tcp://host:port")
        return TcpTransport(m.group(1), int(m.group(2)))
    if "://" in port and not port.startswith(("socket://", "rfc2217://", "loop://")):
        raise InputError(f"--port {port}: expected a serial device (/dev/ttyUSB0, COM3) or tcp://host:port")
    return SerialTransport(port, baud)


@dataclass(frozen=True)
class ProgramLine:
    """A line as sent: its number in the program file (1-based) and its text (no comment, no spaces)."""

    number: int
    text: str


_WORD = re.compile(r"[A-Z][+-]?(\d+\.?\d*|\.\d+)")
_SYSTEM = re.compile(r"\$[A-Z0-9=.$#]*")


def prepare_program(text: str, line_max: int = LINE_MAX_CHARS) -> list[ProgramLine]:
    """Lines to stream: comments, blanks, spaces and ``%`` delimiters removed, checked before anything is sent.

    Raises :class:`~finplan.errors.InputError` naming the line for a line that
    is not a sequence of G-code words (a stray text, a control character), or
    that is longer than grbl's line buffer.
    """
    out = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = re.sub(r"\([^()]*\)", "", raw)  # (comments); a nested or unclosed one is left and refused below
        line = line.split(";", 1)[0]
        line = "".join(line.split()).upper()
        if not line or line == "%":
            continue
        if not line.isascii() or not line.isprintable():
            raise InputError(f"program line {number}: contains a control or non-ASCII character: {raw!r}")
        if not (_SYSTEM.fullmatch(line) or _WORD.sub("", line) == ""):
            raise InputError(f"program line {number}: is not a sequence of G-code words: {raw.strip()!r}")
        if len(line) > line_max:
            raise InputError(f"program line {number}: {len(line)} characters, grbl takes at most {line_max}: "
                             f"{line[:40]}...")
        out.append(ProgramLine(number, line))
    return out


#: G and M codes grbl 1.1 accepts
GRBL_G = {0, 1, 2, 3, 4, 10, 17, 18, 19, 20, 21, 28, 28.1, 30, 30.1, 38.2, 38.3, 38.4, 38.5, 40, 43.1, 49, 53, 54, 55,
          56, 57, 58, 59, 61, 80, 90, 91, 91.1, 92, 92.1, 93, 94}
GRBL_M = {0, 1, 2, 3, 4, 5, 7, 8, 9, 30, 56}
GRBL_LETTERS = set("GMXYZFSTPNIJKRL")


def check_grbl(lines: list[ProgramLine]) -> None:
    """Refuse, before anything is sent, a line grbl would answer with an error (an A axis, G64, an O-word...)."""
    for line in lines:
        if line.text.startswith("$"):
            continue
        for letter, value in re.findall(r"([A-Z])([+-]?(?:\d+\.?\d*|\.\d+))", line.text):
            if letter not in GRBL_LETTERS:
                what = f"grbl has no {letter} axis" if letter in "ABCUVW" else f"grbl does not take {letter} words"
                raise InputError(f"program line {line.number} '{line.text}': {what}; nothing sent")
            code = round(float(value), 1)
            if (letter == "G" and code not in GRBL_G) or (letter == "M" and code not in GRBL_M):
                raise InputError(f"program line {line.number} '{line.text}': grbl does not support "
                                 f"{letter}{value}; nothing sent")


@dataclass(frozen=True)
class StreamResult:
    """What was streamed: lines sent and acknowledged, duration [s], largest buffer fill [bytes]."""

    lines_sent: int
    lines_ok: int
    duration_s: float
    max_fill_bytes: int


class _Lines:
    """Answers from the controller, one line at a time."""

    def __init__(self, transport: Transport, stop: Any = None) -> None:
        self.t = transport
        self.buf = b""
        #: an Event-like stop request, looked at every read (at most every half second); None while stopping
        self.stop = stop

    def next(self, timeout_s: float) -> str | None:
        deadline = time.monotonic() + timeout_s
        while True:
            if self.stop is not None and self.stop.is_set():
                raise _StopNow()
            if b"\n" in self.buf:
                break
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.buf += self.t.read(min(left, 0.5))
        line, self.buf = self.buf.split(b"\n", 1)
        return line.decode("ascii", "replace").strip()


def _stop(transport: Transport, lines: _Lines, log: Callable[[str], None], hold_wait_s: float,
          why: str = "") -> None:
    """Feed hold, wait for the hold to complete, then soft reset to drop the buffered lines."""
    lines.stop = None  # the stop itself is not interrupted by the request that asked for it
    transport.write(b"!")
    log(f"! feed hold ({why})" if why else "! feed hold")
    deadline = time.monotonic() + hold_wait_s
    while time.monotonic() < deadline:
        transport.write(b"?")
        answer = lines.next(min(0.5, max(0.0, deadline - time.monotonic())))
        while answer is not None and not answer.startswith("<"):
            log(f"< {answer}")
            answer = lines.next(0.2)
        if answer is None:
            continue
        log(f"< {answer}")
        if answer.startswith(("<Hold:0", "<Idle", "<Alarm")):
            break
        time.sleep(0.05)
    transport.write(b"\x18")
    log("! soft reset (buffered lines discarded)")


def stream_program(lines: list[ProgramLine], transport: Transport, log: Callable[[str], None] = lambda s: None, *,
                   rx_buffer_bytes: int = RX_BUFFER_BYTES, answer_timeout_s: float = 30.0, wake_s: float = 2.0,
                   hold_wait_s: float = 5.0, on_line: Callable[[int, int], None] | None = None,
                   on_message: Callable[[str], None] | None = None, stop: Any = None) -> StreamResult:
    """Stream ``lines`` (from :func:`prepare_program`) with the character-counting protocol.

    rx_buffer_bytes : the controller's receive buffer [bytes]; at most one byte less is unanswered.
    stop : an Event-like stop request (``is_set()``, optional ``reason``), looked at before every
        line and at least every half second while waiting: once set, feed hold, reset, and
        :class:`StreamStopped`.

    on_line : called as ``on_line(answered, total)`` after every answer.
    on_message : called with a line for the operator (a feed hold being waited out, its release);
        the same line goes to ``log``.
    A controller in Hold or Door (the operator's feed hold, an open door) is
    waited for as long as it takes; ``answer_timeout_s`` counts only while it
    says it is neither moving nor held.
    Raises :class:`GrblError` on ``error:N``, ``ALARM:N``, an Alarm state at
    the start, a reset of the controller or no answer within
    ``answer_timeout_s``; the motion has been stopped (feed hold, soft reset)
    by then.  On ``KeyboardInterrupt`` the feed hold is sent at once and the
    reset once the motion has stopped, before it goes on.
    """
    t0 = time.monotonic()
    reader = _Lines(transport, stop)
    limit = rx_buffer_bytes - 1
    inflight: deque[tuple[ProgramLine, int]] = deque()
    fill = max_fill = sent = ok = 0

    def stamp(text: str) -> None:
        log(f"{time.monotonic() - t0:9.3f} {text}")

    def notify(text: str) -> None:
        stamp(f"# {text}")
        if on_message:
            on_message(text)

    try:
        # wake up: grbl answers blank lines with ok and prints its banner after a reset
        transport.write(b"\r\n\r\n")
        stamp("> (wake up)")
        deadline = time.monotonic() + wake_s
        quiet_until = None
        while time.monotonic() < deadline:
            answer = reader.next(0.25)
            if answer is None:
                if quiet_until is not None or time.monotonic() - t0 > min(0.5, wake_s):
                    break
                continue
            if answer:
                stamp(f"< {answer}")
            if answer.startswith("Grbl"):
                quiet_until = time.monotonic()
        state = None
        deadline = time.monotonic() + min(answer_timeout_s, 5.0)
        while time.monotonic() < deadline and state is None:
            transport.write(b"?")  # asked again every half second: a controller still booting misses it
            until = time.monotonic() + 0.5
            while state is None and time.monotonic() < until:
                answer = reader.next(max(0.0, until - time.monotonic()))
                if answer:
                    stamp(f"< {answer}")
                    if answer.startswith("<"):
                        state = answer[1:].split("|", 1)[0].split(">")[0]
        # let late answers to the wake-up settle, so no stray ok is taken for a line's
        while (answer := reader.next(0.2)) is not None:
            if answer:
                stamp(f"< {answer}")
        if state is None:
            raise GrblError(f"no status report from the controller within {min(answer_timeout_s, 5.0):g} s "
                            f"(is it a grbl?); nothing sent")
        if state.startswith(("Alarm", "Door")):
            raise GrblError(f"the controller is in state {state}: clear it first (home, or $X to unlock); "
                            f"nothing sent")

        def handle(answer: str) -> None:
            nonlocal fill, ok
            if not answer:
                return
            stamp(f"< {answer}")
            if answer == "ok" or answer.startswith("error:"):
                if not inflight:
                    return  # a stray ok (from the wake-up), nothing of ours in flight
                line, n = inflight.popleft()
                fill -= n
                if answer == "ok":
                    ok += 1
                    if on_line:
                        on_line(ok, len(lines))
                    return
                code = int(answer.split(":", 1)[1]) if answer.split(":", 1)[1].isdigit() else -1
                _stop(transport, reader, stamp, hold_wait_s)
                raise GrblError(f"grbl {answer} ({ERRORS.get(code, 'see the grbl error codes')}) at program line "
                                f"{line.number} '{line.text}'; streaming stopped, feed hold and reset sent "
                                f"({ok} lines done)")
            if answer.startswith("ALARM:"):
                code_text = answer.split(":", 1)[1]
                code = int(code_text) if code_text.isdigit() else -1
                at = f" after program line {inflight[0][0].number} '{inflight[0][0].text}'" if inflight else ""
                _stop(transport, reader, stamp, hold_wait_s)
                raise GrblError(f"grbl {answer} ({ALARMS.get(code, 'see the grbl alarm codes')}){at}; "
                                f"streaming stopped ({ok} lines done)")
            if answer.startswith("Grbl"):
                raise GrblError(f"the controller reset itself during streaming ({answer}); {ok} lines done")
            if answer.startswith("<"):
                status[0] = answer[1:].split("|", 1)[0].split(">")[0]
            # [MSG:...], [GC:...] feedback: logged only

        status = [""]

        def answer_one() -> None:
            # grbl answers a line when its block enters the 16-block planner; with the planner full that
            # waits for a block to finish, which may take long.  Silence is not an error while the machine
            # moves (Run, Jog) or while the operator holds it (Hold, Door: waited for, with a message);
            # it is when the controller says it is idle with lines unanswered, or does not answer at all.
            held_since = None
            while True:
                answer = reader.next(answer_timeout_s if held_since is None else 1.0)
                if answer is not None:
                    handle(answer)
                    if answer == "ok" or answer.startswith("error:"):
                        if held_since is not None:
                            notify(f"feed hold released after {time.monotonic() - held_since:.1f} s; "
                                   f"streaming goes on")
                        return
                    continue
                status[0] = ""
                transport.write(b"?")
                until = time.monotonic() + 2.0
                while not status[0] and time.monotonic() < until:
                    got = reader.next(max(0.0, until - time.monotonic()))
                    if got is None:
                        break
                    handle(got)
                    if got == "ok" or got.startswith("error:"):
                        if held_since is not None:
                            notify(f"feed hold released after {time.monotonic() - held_since:.1f} s; "
                                   f"streaming goes on")
                        return
                state_now = status[0]
                if state_now.startswith(("Hold", "Door")):
                    if held_since is None:
                        held_since = time.monotonic()
                        notify(f"the controller is in {state_now} (feed hold or door): waiting for the "
                               f"operator to resume (cycle start ~); {ok}/{len(lines)} lines done")
                    continue
                if state_now.startswith(("Run", "Jog")):
                    if held_since is not None:
                        notify(f"feed hold released after {time.monotonic() - held_since:.1f} s; "
                               f"streaming goes on")
                        held_since = None
                    continue
                _stop(transport, reader, stamp, hold_wait_s)
                raise GrblError(f"no answer from the controller within {answer_timeout_s:g} s "
                                f"({len(inflight)} lines unanswered, {ok} done, state "
                                f"{state_now or 'unknown: no status report'}); feed hold and reset sent")

        for line in lines:
            if stop is not None and stop.is_set():
                raise _StopNow()
            n = len(line.text) + 1
            while inflight and fill + n > limit:
                answer_one()
            transport.write(line.text.encode("ascii") + b"\n")
            inflight.append((line, n))
            fill += n
            sent += 1
            max_fill = max(max_fill, fill)
            stamp(f"> {line.text}")
            # take answers already there without waiting, so the log follows the controller closely
            while inflight and b"\n" in reader.buf:
                handle(reader.next(0.0) or "")
        while inflight:
            answer_one()
    except _StopNow:
        why = str(getattr(stop, "reason", "") or "stop requested")
        stamp(f"# stop requested ({why}) with {ok} of {len(lines)} lines done: feed hold, then reset")
        _stop(transport, reader, stamp, hold_wait_s, why)
        raise StreamStopped(f"streaming stopped with {ok} of {len(lines)} lines done: feed hold and soft reset "
                            f"sent") from None
    except KeyboardInterrupt:
        try:
            transport.write(b"!")  # at once, before anything else
            stamp("! feed hold (interrupted)")
            _stop(transport, reader, stamp, hold_wait_s)  # its ! again is harmless; then the reset
        except Exception as exc:  # noqa: BLE001 - the controller lost meanwhile: the interrupt goes on all the same
            stamp(f"# {type(exc).__name__}: {exc}")
        raise
    return StreamResult(sent, ok, time.monotonic() - t0, max_fill)


def stream_text(text: str, port: str, log: Callable[[str], None] = lambda s: None, **kw: Any) -> StreamResult:
    """Prepare ``text`` and stream it to ``port``; the connection is closed afterwards."""
    lines = prepare_program(text)
    check_grbl(lines)
    transport = open_transport(port)
    try:
        return stream_program(lines, transport, log, **kw)
    finally:
        transport.close()
