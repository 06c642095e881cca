"""The robot backend ``ur``: sends the URScript program to a Universal Robots controller and follows the run.

>>> from finplan.backends import get_backend, RunOptions                     # doctest: +SKIP
>>> get_backend("ur").run(plan, RunOptions(out_dir=Path("out"), port="192.168.1.10", execute=True))  # doctest: +SKIP

``finplan run RECIPE --backend ur --host HOST --execute``:

* The program is :func:`finplan.program.urscript.urscript_program` of the
  plan's trajectory (``program.script`` in the run folder).  Before anything
  is sent it is checked again here (:func:`check_script`): one ``def ...():``
  block and nothing after its ``end`` (a line outside it would run on its
  own), printable ASCII, and every pose it commands, taken back to the
  workpiece frame through ``robot.base``, inside ``machine.workspace_mm``, and
  every tool speed within ``machine.max_feed_mm_s``.  The plan went through
  the limits gate of :func:`finplan.backends.dispatch` before that.
* The controller's state is read first (robot powered and brakes released,
  no protective or emergency stop, no program running: otherwise nothing is
  sent), then the program is sent as plain text to the script interface
  (secondary client, TCP port 30002) and followed until it ends.
* State stream: RTDE through ``ur_rtde`` (``pip install 'finplan[ur]'``, TCP
  port 30004) when it is installed, else the primary client interface (TCP
  port 30001, robot state at 10 Hz), whose robot messages (runtime and syntax
  errors of the program) are read in both cases.  ``options.extra['state']``
  (``"rtde"`` or ``"primary"``) chooses.
* A protective or emergency stop, a program error, a lost controller, Ctrl-C,
  SIGTERM, ``options.timeout_s`` or ``options.stop`` set (the timeout, SIGTERM
  or Ctrl-C of :func:`finplan.campaign.single.run_recipe`, which runs the
  backend in a worker thread): the program is stopped (the dashboard
  server's ``stop`` on TCP port 29999; if that fails, a short program with
  ``stopl`` on the script port) and the run fails (:class:`URError`, exit 1;
  an interrupt goes on as ``KeyboardInterrupt``).
* ``stream.log`` in the run folder has every line sent (``>``), every state
  change and robot message received (``<``) and every stop (``!``), with time,
  flushed line by line.

Address: ``options.port`` is ``HOST``, ``HOST:PORT`` or ``tcp://HOST:PORT``
(``PORT`` the script port); ``options.extra`` may set ``script_port``,
``primary_port``, ``dashboard_port`` (RTDE's 30004 is fixed by ``ur_rtde``).
"""

from __future__ import annotations

import math
import re
import signal
import socket
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from .. import __version__
from ..errors import BackendError, InputError, LimitError, Terminated
from .base import Capabilities, RunOptions, RunResult

if TYPE_CHECKING:  # pragma: no cover
    from ..campaign.spec import MachineSpec
    from ..planning import Plan
    from ..recipe import Recipe

__all__ = ["URBackend", "URError", "URStopped", "RobotState", "RobotMessage", "PrimaryParser", "PrimaryStream",
           "RtdeStream",
           "ControllerAddress", "controller_address", "check_script", "script_poses", "stop_program",
           "ROBOT_MODES", "SAFETY_MODES", "PORTS"]

#: the controller's TCP ports
PORTS = {"script": 30002, "primary": 30001, "dashboard": 29999, "rtde": 30004}

#: robot modes (primary interface and RTDE)
ROBOT_MODES = {-1: "NO_CONTROLLER", 0: "DISCONNECTED", 1: "CONFIRM_SAFETY", 2: "BOOTING", 3: "POWER_OFF",
               4: "POWER_ON", 5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING", 8: "UPDATING_FIRMWARE"}
ROBOT_MODE_RUNNING = 7
#: safety modes (RTDE ``safety_mode``)
SAFETY_MODES = {1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY", 5: "SAFEGUARD_STOP",
                6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP", 8: "VIOLATION", 9: "FAULT",
                10: "VALIDATE_JOINT_ID", 11: "UNDEFINED_SAFETY_MODE", 12: "AUTOMATIC_MODE_SAFEGUARD_STOP",
                13: "SYSTEM_THREE_POSITION_ENABLING_STOP"}
_SAFETY_OK = {1, 2}
_EMERGENCY = {6, 7}
#: RTDE ``runtime_state``: 2 playing, 3 pausing, 4 paused, 5 resuming (0 stopping, 1 stopped)
_RUNTIME_RUNNING = {2, 3, 4, 5}

# primary interface message and sub-package types
_MSG_ROBOT_STATE = 16
_MSG_ROBOT_MESSAGE = 20
_SUB_ROBOT_MODE = 0
_SUB_CARTESIAN = 4
_SUB_FORCE_MODE = 7
_RM_TEXT, _RM_VERSION, _RM_ERROR_CODE, _RM_KEY, _RM_RUNTIME_EXCEPTION = 0, 3, 6, 7, 10
_RM_NAMES = {_RM_TEXT: "text", 1: "program label", 2: "variable update", _RM_VERSION: "version", 5: "safety mode",
             _RM_ERROR_CODE: "error code", _RM_KEY: "key", 9: "request value",
             _RM_RUNTIME_EXCEPTION: "runtime exception"}
#: largest primary message accepted [bytes] (a corrupt length must not make the reader wait forever)
_MSG_MAX_BYTES = 1 << 20

#: deceleration of the fallback stop program [m/s^2]
STOP_DECEL_M_S2 = 1.2
#: a sample is in contact when its force reaches this fraction of process.force_n [-]
CONTACT_FRACTION = 0.5

_SUMMARY_KEYS = ("force_mean_n", "force_std_n", "force_pp_n", "force_max_abs_error_n", "overshoot_pct",
                 "delay_time_s", "rise_time_s", "response_time_s", "removal_mean_um", "removal_cv",
                 "sa_before_um", "sa_after_um", "ra_um", "duration_s", "wall_s")


class URError(BackendError):
    """The controller refused the program, stopped it (protective or emergency stop), or was lost."""


class URStopped(URError):
    """The run was stopped on request (``options.stop``: a timeout, SIGTERM, Ctrl-C)."""


# --- what the controller says ------------------------------------------------------------------------------


@dataclass(frozen=True)
class RobotState:
    """One state sample.

    robot_mode : ROBOT_MODES code.
    safety_mode : SAFETY_MODES code (None when the stream does not carry it).
    protective_stop, emergency_stop : the safety system stopped the robot.
    program_running : a program runs (paused counts as running).
    tcp_force_n : (6,) TCP wrench [N, N m], or None.
    tcp_pose : (6,) TCP pose in the robot base frame [m, rad rotation vector], or None.
    """

    robot_mode: int
    safety_mode: int | None
    protective_stop: bool
    emergency_stop: bool
    program_running: bool
    program_paused: bool = False
    tcp_force_n: tuple[float, ...] | None = None
    tcp_pose: tuple[float, ...] | None = None

    @property
    def stopped_by_safety(self) -> bool:
        return self.protective_stop or self.emergency_stop or (
            self.safety_mode is not None and self.safety_mode not in _SAFETY_OK)

    def safety_text(self) -> str:
        if self.emergency_stop:
            return "emergency stop"
        if self.protective_stop:
            return "protective stop"
        if self.safety_mode is not None and self.safety_mode not in _SAFETY_OK:
            return f"safety mode {SAFETY_MODES.get(self.safety_mode, self.safety_mode)}"
        return "normal"

    def key(self) -> tuple:
        """What a state change is (force and pose left out)."""
        return (self.robot_mode, self.safety_mode, self.protective_stop, self.emergency_stop,
                self.program_running, self.program_paused)

    def describe(self) -> str:
        mode = ROBOT_MODES.get(self.robot_mode, str(self.robot_mode))
        text = (f"state robot_mode={mode} safety={self.safety_text()} program_running={int(self.program_running)}"
                f"{' paused' if self.program_paused else ''}")
        if self.tcp_force_n is not None:
            text += f" force_n={_norm3(self.tcp_force_n):.3f}"
        return text


@dataclass(frozen=True)
class RobotMessage:
    """A robot message of the primary interface: ``kind`` (robot message type), its text, script line and column."""

    kind: int
    text: str
    line: int | None = None
    column: int | None = None
    code: int | None = None

    @property
    def is_program_error(self) -> bool:
        return self.kind == _RM_RUNTIME_EXCEPTION

    def describe(self) -> str:
        where = f" at script line {self.line}, column {self.column}" if self.line is not None else ""
        code = f" code {self.code}" if self.code is not None else ""
        return f"message {_RM_NAMES.get(self.kind, self.kind)}{code}{where}: {self.text}"


def _norm3(v: Any) -> float:
    return math.sqrt(float(v[0]) ** 2 + float(v[1]) ** 2 + float(v[2]) ** 2)


class PrimaryParser:
    """Incremental parser of the primary/secondary client interface stream (big-endian binary messages).

    Each message is ``int32 size`` (the whole message), ``uint8 type``, then its
    body.  Robot state (type 16) is a sequence of sub-packages ``uint32 size,
    uint8 type, data``: robot mode data (0), cartesian info (4), force mode
    data (7) are read, the others skipped.  Robot messages (type 20) are
    ``uint64 timestamp, int8 source, uint8 robot message type`` and a body;
    runtime exceptions (10: ``int32 line, int32 column, text``), error codes
    (6), key (7) and text (0) messages are read.  Unknown types are skipped by
    their size, as the interface's documentation asks of clients.
    """

    def __init__(self) -> None:
        self.buf = bytearray()

    def feed(self, data: bytes) -> list[RobotState | RobotMessage]:
        self.buf += data
        out: list[RobotState | RobotMessage] = []
        while len(self.buf) >= 5:
            size = struct.unpack_from(">i", self.buf, 0)[0]
            if size < 5 or size > _MSG_MAX_BYTES:
                raise URError(f"corrupt primary interface stream (message size {size})")
            if len(self.buf) < size:
                break
            mtype = self.buf[4]
            body = bytes(self.buf[5:size])
            del self.buf[:size]
            if mtype == _MSG_ROBOT_STATE:
                state = self._state(body)
                if state is not None:
                    out.append(state)
            elif mtype == _MSG_ROBOT_MESSAGE:
                msg = self._message(body)
                if msg is not None:
                    out.append(msg)
        return out

    @staticmethod
    def _state(body: bytes) -> RobotState | None:
        at = 0
        mode = force = pose = None
        while at + 5 <= len(body):
            sub_size = struct.unpack_from(">I", body, at)[0]
            if sub_size < 5 or at + sub_size > len(body):
                raise URError(f"corrupt robot state message (sub-package size {sub_size})")
            sub_type = body[at + 4]
            data = body[at + 5:at + sub_size]
            if sub_type == _SUB_ROBOT_MODE and len(data) >= 17:
                # uint64 timestamp, 7 bools (real robot connected, enabled, power on, emergency stopped,
                # protective stopped, program running, program paused), uint8 robot mode, uint8 control mode
                mode = struct.unpack_from(">Q7?bB", data, 0)
            elif sub_type == _SUB_FORCE_MODE and len(data) >= 48:
                force = struct.unpack_from(">6d", data, 0)
            elif sub_type == _SUB_CARTESIAN and len(data) >= 48:
                pose = struct.unpack_from(">6d", data, 0)
            at += sub_size
        if mode is None:
            return None
        _, _, _, _, estop, pstop, running, paused, robot_mode, _ = mode
        return RobotState(robot_mode=int(robot_mode), safety_mode=None, protective_stop=bool(pstop),
                          emergency_stop=bool(estop), program_running=bool(running), program_paused=bool(paused),
                          tcp_force_n=force, tcp_pose=pose)

    @staticmethod
    def _message(body: bytes) -> RobotMessage | None:
        if len(body) < 10:
            return None
        kind = body[9]
        data = body[10:]

        def text(b: bytes) -> str:
            return " ".join(b.decode("utf-8", "replace").split())

        if kind == _RM_RUNTIME_EXCEPTION and len(data) >= 8:
            line, column = struct.unpack_from(">ii", data, 0)
            return RobotMessage(kind, text(data[8:]), line, column)
        if kind == _RM_ERROR_CODE and len(data) >= 17:
            code, _arg, _level, _dtype, _dval = struct.unpack_from(">iiiBI", data, 0)
            return RobotMessage(kind, text(data[17:]), code=code)
        if kind == _RM_KEY and len(data) >= 9:
            code, _arg, n = struct.unpack_from(">iiB", data, 0)
            title = text(data[9:9 + n])
            rest = text(data[9 + n:])
            return RobotMessage(kind, f"{title}: {rest}" if rest else title, code=code)
        if kind == _RM_TEXT:
            return RobotMessage(kind, text(data))
        if kind == _RM_VERSION:
            return None
        return RobotMessage(kind, text(data))


class PrimaryStream:
    """The primary client interface (port 30001): robot state at 10 Hz and robot messages."""

    name = "primary interface"

    def __init__(self, host: str, port: int, connect_timeout_s: float = 5.0) -> None:
        self.where = f"{host}:{port}"
        try:
            self.sock = socket.create_connection((host, port), timeout=connect_timeout_s)
        except OSError as exc:
            raise URError(f"cannot connect to the controller's primary interface {self.where} "
                          f"({exc.strerror or exc}); nothing sent") from None
        self.parser = PrimaryParser()

    def poll(self, timeout_s: float) -> list[RobotState | RobotMessage]:
        self.sock.settimeout(max(timeout_s, 0.001))
        try:
            data = self.sock.recv(65536)
        except socket.timeout:
            return []
        except OSError as exc:
            raise URError(f"connection to the controller lost ({exc.strerror or exc})") from None
        if not data:
            raise URError(f"the controller closed the primary interface connection ({self.where})")
        return self.parser.feed(data)

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:  # pragma: no cover
            pass


#: RTDE outputs the backend asks for (only these: a small recipe)
RTDE_VARIABLES = ["timestamp", "robot_mode", "safety_mode", "runtime_state", "actual_TCP_force",
                  "actual_TCP_pose"]


class RtdeStream:
    """RTDE (port 30004) through ``ur_rtde``'s ``RTDEReceiveInterface``: a state sample per ``poll``.

    ``interface`` may be given (any object with ``getRobotMode``, ``getSafetyMode``,
    ``getRuntimeState``, ``getActualTCPForce``, ``getActualTCPPose``, ``getTimestamp``,
    ``isConnected``, ``disconnect``); otherwise one is opened on ``host``.
    """

    name = "RTDE"

    def __init__(self, host: str, frequency_hz: float = -1.0, interface: Any = None) -> None:
        if interface is None:
            try:
                import rtde_receive
            except ImportError:
                raise InputError("the RTDE state stream needs ur_rtde: pip install 'finplan[ur]' "
                                 "(or use the primary interface: extra state='primary')") from None
            try:
                interface = rtde_receive.RTDEReceiveInterface(host, frequency_hz, RTDE_VARIABLES)
            except RuntimeError as exc:
                raise URError(f"cannot connect to the controller's RTDE interface {host}:{PORTS['rtde']} "
                              f"({exc}); nothing sent") from None
        self.rtde = interface
        self.last_ts: float | None = None

    def poll(self, timeout_s: float) -> list[RobotState | RobotMessage]:
        end = time.monotonic() + timeout_s
        while True:
            if not self.rtde.isConnected():
                raise URError("connection to the controller's RTDE interface lost")
            ts = float(self.rtde.getTimestamp())
            if ts != self.last_ts:
                self.last_ts = ts
                break
            if time.monotonic() >= end:
                return []
            time.sleep(min(0.002, max(0.0, end - time.monotonic())))
        safety = int(self.rtde.getSafetyMode())
        runtime = int(self.rtde.getRuntimeState())
        return [RobotState(robot_mode=int(self.rtde.getRobotMode()), safety_mode=safety,
                           protective_stop=safety == 3, emergency_stop=safety in _EMERGENCY,
                           program_running=runtime in _RUNTIME_RUNNING, program_paused=runtime in (3, 4),
                           tcp_force_n=tuple(float(v) for v in self.rtde.getActualTCPForce()),
                           tcp_pose=tuple(float(v) for v in self.rtde.getActualTCPPose()))]

    def close(self) -> None:
        try:
            self.rtde.disconnect()
        except Exception:  # noqa: BLE001 - closing a lost connection
            pass


def rtde_available() -> bool:
    try:
        import rtde_receive  # noqa: F401
    except ImportError:
        return False
    return True


# --- where the controller is -------------------------------------------------------------------------------


@dataclass(frozen=True)
class ControllerAddress:
    host: str
    script_port: int = PORTS["script"]
    primary_port: int = PORTS["primary"]
    dashboard_port: int = PORTS["dashboard"]

    def __str__(self) -> str:
        return f"{self.host}:{self.script_port}"


def controller_address(port: str, extra: dict | None = None) -> ControllerAddress:
    """``HOST``, ``HOST:PORT``, ``[IPv6]:PORT`` or ``tcp://HOST:PORT`` (the script port), ports from ``extra``."""
    extra = dict(extra or {})
    text = port.strip()
    if text.startswith("tcp://"):
        text = text[len("tcp://"):]
    elif "://" in text:
        raise InputError(f"--host {port}: expected a host name or address (HOST, HOST:PORT or tcp://HOST:PORT)")
    m = re.fullmatch(r"\[([0-9A-Fa-f:.]+)\](?::(\d+))?|([A-Za-z0-9._-]+)(?::(\d+))?", text)
    if not m:
        raise InputError(f"--host {port}: expected a host name or address (HOST, HOST:PORT or tcp://HOST:PORT)")
    host = m.group(1) or m.group(3)
    script = m.group(2) or m.group(4)
    ports = {"script_port": int(script) if script else PORTS["script"],
             "primary_port": PORTS["primary"], "dashboard_port": PORTS["dashboard"]}
    for k in ports:
        if k in extra:
            ports[k] = int(extra[k])
    for k, v in ports.items():
        if not 0 < v < 65536:
            raise InputError(f"--host {port}: {k} {v} is not a TCP port")
    return ControllerAddress(host, **ports)


# --- the program, checked before it is sent ----------------------------------------------------------------

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_POSE = re.compile(rf"p\[\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*\]")
_MOVE = re.compile(r"^\s*(movel|movep|movej|movec|servoc)\s*\((.*)\)\s*(?:#.*)?$")
_KW = re.compile(rf"\b(a|v|r|t)\s*=\s*({_NUM}|[A-Za-z_][A-Za-z0-9_]*)")
_ASSIGN = re.compile(rf"^\s*(?:global\s+|local\s+)?([A-Za-z_][A-Za-z0-9_]*)\s*=\s*({_NUM})\s*(?:#.*)?$")


def script_poses(text: str) -> list[dict[str, Any]]:
    """The moves of a URScript text: program line, command, target pose (6,) [m, rad], ``v`` [m/s] or None.

    Only literal poses ``p[...]`` are read (the poses finplan writes); a move
    whose target is not a literal pose is listed with ``pose`` None.  ``v``
    may be a number or a variable assigned a number earlier (``fp_v = 0.02``);
    it is a tool speed [m/s] for ``movel``/``movep``/``movec`` only (``movej``'s
    is a joint speed, not listed).
    """
    out = []
    names: dict[str, float] = {}
    for number, raw in enumerate(text.splitlines(), start=1):
        a = _ASSIGN.match(raw)
        if a:
            names[a.group(1)] = float(a.group(2))
            continue
        m = _MOVE.match(raw)
        if not m:
            continue
        args = m.group(2)
        pose = _POSE.search(args)
        kws = {}
        for k, v in _KW.findall(_POSE.sub("P", args)):
            kws[k] = names.get(v, math.nan) if v[:1].isalpha() or v[:1] == "_" else float(v)
        v_m_s = kws.get("v") if m.group(1) in ("movel", "movep", "movec") else None
        out.append({"line": number, "command": m.group(1),
                    "pose": tuple(float(g) for g in pose.groups()) if pose else None, "v_m_s": v_m_s})
    return out


def _rotvec_T(pose: Any) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.asarray(pose[3:6], dtype=float)).as_matrix()
    T[:3, 3] = np.asarray(pose[:3], dtype=float) * 1000.0
    return T


def _base_T(recipe: "Recipe") -> np.ndarray:
    """``robot.base`` (the robot base in the workpiece frame, mm), identity without a ``robot:`` section."""
    robot = getattr(recipe, "robot", None)
    if robot is None:
        return np.eye(4)
    return np.asarray(robot.base_T(), dtype=float)


def check_script(text: str, recipe: "Recipe", source: str = "program.script") -> int:
    """Refuse a URScript text that could run more than the one program, or whose moves leave the machine limits.

    Returns the number of moves checked.  Raises :class:`~finplan.errors.InputError`
    for a text that is not exactly one ``def NAME():`` ... ``end`` block of
    printable ASCII (comments and blank lines around it allowed), and
    :class:`~finplan.errors.LimitError` for a pose (in the workpiece frame,
    through ``robot.base``) outside ``machine.workspace_mm`` or a speed ``v``
    above ``machine.max_feed_mm_s``.
    """
    import dataclasses

    from ..limits import LimitReport, LimitViolation, check_points, exceeds

    lines = text.splitlines()
    code = [(i, ln) for i, ln in enumerate(lines, start=1) if ln.strip() and not ln.lstrip().startswith("#")]
    for i, ln in enumerate(lines, start=1):
        if not ln.isascii() or not all(c.isprintable() or c == "\t" for c in ln):
            raise InputError(f"{source} line {i}: contains a control or non-ASCII character; nothing sent")
    if not code or not re.fullmatch(r"def [A-Za-z_][A-Za-z0-9_]*\(\):\s*(#.*)?", code[0][1]):
        where = f"line {code[0][0]}" if code else "the text"
        raise InputError(f"{source} {where}: a URScript program must start with 'def NAME():'; nothing sent")
    if not re.fullmatch(r"end\s*(#.*)?", code[-1][1]):
        raise InputError(f"{source} line {code[-1][0]}: the program must end with 'end' at column 0; nothing sent")
    for i, ln in code[1:-1]:
        if not ln[:1].isspace():
            raise InputError(f"{source} line {i}: a statement outside the program's def block (it would run "
                             f"on its own): {ln.strip()[:60]!r}; nothing sent")
    moves = script_poses(text)
    machine = recipe.machine
    posed = [mv for mv in moves if mv["pose"] is not None]
    found: list[LimitViolation] = []
    if posed and getattr(machine, "workspace_mm", None) is not None:
        base = _base_T(recipe)
        pts = np.array([(base @ _rotvec_T(mv["pose"]))[:3, 3] for mv in posed])
        found += [dataclasses.replace(v, line=posed[v.index]["line"], index=None, point_mm=None, t_s=None)
                  for v in check_points(pts, machine)]
    vmax = getattr(machine, "max_feed_mm_s", None)
    speeds = [mv for mv in moves if mv["v_m_s"] is not None]
    if speeds and vmax is not None:
        v_mm_s = np.array([mv["v_m_s"] * 1000.0 for mv in speeds])
        unknown = [mv["line"] for mv in speeds if math.isnan(mv["v_m_s"])]
        if unknown:
            raise InputError(f"{source} line {unknown[0]}: the move's speed v is a variable with no number "
                             f"assigned before it: it cannot be checked against machine.max_feed_mm_s; nothing sent")
        bad = exceeds(v_mm_s, vmax)
        if bad.any():
            i = int(np.argmax(np.where(bad, v_mm_s, -np.inf)))
            found.append(LimitViolation("feed", float(v_mm_s[i]), float(vmax), "mm/s", "machine.max_feed_mm_s",
                                        count=int(bad.sum()), line=speeds[i]["line"]))
    if found:
        raise LimitError(LimitReport((), tuple(found)).message(source))
    return len(moves)


# --- stopping ----------------------------------------------------------------------------------------------


def stop_program(addr: ControllerAddress, log: Callable[[str], None], timeout_s: float = 3.0) -> bool:
    """Stop the running program: the dashboard server's ``stop``; if that fails, a ``stopl`` program on the script port.

    Returns True when the controller acknowledged a stop (``Stopped`` from the
    dashboard, or the stop program was delivered).  Never raises: it runs
    while another failure is being reported.
    """
    try:
        with socket.create_connection((addr.host, addr.dashboard_port), timeout=timeout_s) as s:
            s.settimeout(timeout_s)
            f = s.makefile("rwb", buffering=0)
            hello = f.readline().decode("ascii", "replace").strip()
            log(f"< dashboard: {hello}")
            s.sendall(b"stop\n")
            log("! dashboard: stop")
            answer = f.readline().decode("ascii", "replace").strip()
            log(f"< dashboard: {answer}")
            if answer.lower().startswith("stopped"):
                return True
    except OSError as exc:
        log(f"! dashboard {addr.host}:{addr.dashboard_port} unreachable ({exc.strerror or exc})")
    program = f"def finplan_stop():\n  stopl({STOP_DECEL_M_S2:g})\nend\n"
    try:
        with socket.create_connection((addr.host, addr.script_port), timeout=timeout_s) as s:
            s.sendall(program.encode("ascii"))
        for line in program.splitlines():
            log(f"> {line}")
        log("! stop program sent to the script port")
        return True
    except OSError as exc:
        log(f"! stop program could not be sent to {addr} ({exc.strerror or exc})")
        return False


class _Terminated(Terminated):
    """SIGTERM during a run in the main thread: handled like Ctrl-C (the program is stopped first)."""


# --- progress along the path -------------------------------------------------------------------------------


class _Progress:
    """Where along the trajectory the TCP is: the nearest point, searched forward from the last one."""

    def __init__(self, plan: "Plan") -> None:
        tr = plan.trajectory
        base_inv = np.linalg.inv(_base_T(plan.recipe))
        pts = np.column_stack([tr.points_mm, np.ones(tr.n)]) @ base_inv.T
        self.points_m = pts[:, :3] / 1000.0  # in the robot base frame [m]
        self.n = tr.n
        self.k = 0
        self.window = max(64, self.n // 16)

    def update(self, pose: Any) -> int:
        if pose is None or self.n == 0:
            return self.k
        p = np.asarray(pose[:3], dtype=float)
        hi = min(self.n, self.k + self.window)
        d = np.einsum("ij,ij->i", self.points_m[self.k:hi] - p, self.points_m[self.k:hi] - p)
        self.k += int(np.argmin(d))
        return self.k


# --- the backend -------------------------------------------------------------------------------------------


@dataclass
class _Run:
    t: list[float] = field(default_factory=list)
    force: list[tuple[float, ...]] = field(default_factory=list)
    pose: list[tuple[float, ...]] = field(default_factory=list)
    running: list[int] = field(default_factory=list)
    states: int = 0
    messages: int = 0


class URBackend:
    """Writes the URScript program; with an address (``--host``) sends it to a UR controller and follows the run."""

    name = "ur"
    version = __version__
    capabilities = Capabilities(write_program=True, stream=True)
    #: the keys a summary may hold (a campaign's response is checked against them before any run)
    summary_keys = _SUMMARY_KEYS + ("program_lines", "states_received", "messages_received", "contact_samples")

    def capabilities_for(self, options: RunOptions) -> Capabilities:
        return Capabilities(write_program=True, stream=True, moves_hardware=bool(options.port))

    def warm_up(self) -> None:
        from ..program import rotations, urscript  # noqa: F401

    def check_recipe(self, recipe: "Recipe") -> None:
        """A recipe whose ``robot:`` is not a Universal Robots arm cannot run here (InputError)."""
        robot = getattr(recipe, "robot", None)
        model = str(getattr(robot, "model", "") or "") if robot is not None else ""
        if model and not model.lower().endswith(".urdf") and not model.lower().startswith("ur"):
            raise InputError(f"{getattr(recipe, 'source', '') or 'recipe'}: robot.model '{model}' is not a "
                             f"Universal Robots arm: backend 'ur' sends URScript to UR controllers only")

    def program(self, plan: "Plan") -> str:
        """The URScript program, checked (:func:`check_script`)."""
        from ..program.urscript import urscript_program

        text = urscript_program(plan.trajectory, plan.recipe)
        check_script(text, plan.recipe, getattr(plan.recipe, "source", "") or "program.script")
        return text

    def comment(self, text: str) -> str:
        """``text`` as one URScript comment line (``run --dry-run`` puts its notes in the program)."""
        return "# " + " ".join(str(text).split())

    def preview(self, plan: "Plan", options: RunOptions) -> str:
        text = self.program(plan)
        if options.port:
            addr = controller_address(options.port, dict(options.extra))
            n = len(text.splitlines())
            return text.rstrip("\n") + (f"\n# dry run: would send {n} lines ({len(text.encode('ascii'))} bytes) "
                                        f"to {addr} and follow it on the {self._state_kind(options)} stream\n")
        return text

    @staticmethod
    def _state_kind(options: RunOptions) -> str:
        kind = str(dict(options.extra).get("state", "rtde" if rtde_available() else "primary"))
        if kind not in ("rtde", "primary"):
            raise InputError(f"backend 'ur': state stream '{kind}' unknown (expected rtde or primary)")
        return kind

    def run(self, plan: "Plan", options: RunOptions) -> RunResult:
        t0 = time.perf_counter()
        text = self.program(plan)
        files: dict[str, Path] = {}
        log: list[str] = [f"ur: program of {len(text.splitlines())} lines"]
        if options.out_dir is not None:
            from ..fileio import write_text_atomic

            path = Path(options.out_dir) / "program.script"
            write_text_atomic(path, text)
            files["program.script"] = path
            log.append(f"ur: wrote {path}")
        summary = {k: math.nan for k in _SUMMARY_KEYS}
        summary.update(duration_s=plan.trajectory.duration_s, program_lines=float(len(text.splitlines())))
        trace: dict[str, Any] = {}
        if options.port:
            if not options.execute:
                raise InputError(f"backend 'ur' with --host {options.port} moves a real robot: add --execute")
            from ..limits import has_limits

            if not has_limits(plan.recipe.machine) and getattr(plan.recipe, "robot", None) is None:
                raise InputError(f"{getattr(plan.recipe, 'source', '')}: backend 'ur' moves a real robot and the "
                                 f"recipe has neither machine: limits nor a robot: section; nothing was sent")
            run = self._send_and_follow(plan, text, options, files, log)
            summary.update(self._summary(plan, run))
            trace = self._trace(run)
        summary["wall_s"] = time.perf_counter() - t0
        return RunResult(summary=summary, trace=trace, files=files, log=log, backend=self.name)

    # the run itself

    def _send_and_follow(self, plan: "Plan", text: str, options: RunOptions, files: dict[str, Path],
                         log: list[str]) -> _Run:
        extra = dict(options.extra)
        addr = controller_address(options.port, extra)
        kind = self._state_kind(options)
        start_timeout_s = float(extra.get("start_timeout_s", 10.0))
        state_timeout_s = float(extra.get("state_timeout_s", 5.0))
        fh = None
        if options.out_dir is not None:
            path = Path(options.out_dir) / "stream.log"
            fh = open(path, "w", encoding="utf-8")  # flushed line by line: after a crash it still tells
            files["stream.log"] = path
        t_start = time.monotonic()

        def write(entry: str) -> None:
            stamped = f"{time.monotonic() - t_start:9.3f} {entry}"
            if fh is not None:
                fh.write(stamped + "\n")
                fh.flush()
            else:
                log.append(stamped)

        def tell(fraction: float, message: str) -> None:
            if options.progress:
                options.progress(fraction, message)

        previous = None
        if threading.current_thread() is threading.main_thread():
            def on_term(signum: int, frame: Any) -> None:
                raise _Terminated()

            previous = signal.signal(signal.SIGTERM, on_term)
        streams: list[Any] = []
        run = _Run()
        sent = False
        try:
            write(f"# controller {addr.host}: script port {addr.script_port}, state stream {kind}")
            primary = None
            try:
                primary = PrimaryStream(addr.host, addr.primary_port, state_timeout_s)
                streams.append(primary)
            except URError as exc:
                if kind == "primary":
                    raise
                write(f"# primary interface unavailable ({exc}): program errors are not read")
            if kind == "rtde":
                streams.insert(0, RtdeStream(addr.host, float(extra.get("rtde_frequency_hz", -1.0)),
                                             extra.get("rtde_interface")))
            state_source = streams[0]
            progress: _Progress | None = None
            last_key = None
            last_state: RobotState | None = None

            def poll(timeout_s: float) -> list[RobotState | RobotMessage]:
                nonlocal last_key, last_state
                if options.stop is not None and options.stop.is_set():
                    where = (f"near trajectory point {progress.k}/{progress.n}: the program was stopped"
                             if progress is not None else "the program was stopped" if sent else "nothing sent")
                    raise URStopped(f"run stopped on request ({options.stop.reason or 'stop'}), {where}")
                got: list[RobotState | RobotMessage] = []
                for s in streams:
                    for ev in s.poll(timeout_s if s is state_source else 0.0):
                        if isinstance(ev, RobotMessage):
                            run.messages += 1
                            write(f"< {ev.describe()}")
                            got.append(ev)
                        elif s is state_source:
                            run.states += 1
                            if ev.key() != last_key:
                                write(f"< {ev.describe()}")
                                last_key = ev.key()
                            last_state = ev
                            got.append(ev)
                return got

            # 1. the controller is ready: nothing is sent otherwise
            deadline = time.monotonic() + state_timeout_s
            while last_state is None and time.monotonic() < deadline:
                poll(min(0.25, max(0.0, deadline - time.monotonic())))
            if last_state is None:
                raise URError(f"no state from the controller {addr.host} on its {state_source.name} within "
                              f"{state_timeout_s:g} s; nothing sent")
            st = last_state
            if st.stopped_by_safety:
                raise URError(f"the robot is in {st.safety_text()}: clear it on the teach pendant first; nothing sent")
            if st.robot_mode != ROBOT_MODE_RUNNING:
                raise URError(f"the robot is in mode {ROBOT_MODES.get(st.robot_mode, st.robot_mode)}: power it on "
                              f"and release the brakes first; nothing sent")
            if st.program_running:
                raise URError("a program is already running on the controller: stop it first; nothing sent")
            # 2. send
            try:
                with socket.create_connection((addr.host, addr.script_port), timeout=state_timeout_s) as s:
                    sent = True
                    s.sendall(text.encode("ascii"))
            except OSError as exc:
                raise URError(f"cannot send the program to {addr} ({exc.strerror or exc})") from None
            for line in text.splitlines():
                write(f"> {line}")
            write(f"# sent {len(text.splitlines())} lines to {addr}")
            log.append(f"ur: sent {len(text.splitlines())} lines to {addr}")
            tell(0.0, "program sent")
            # 3. it starts, runs, ends
            progress = _Progress(plan)
            started = None
            deadline = time.monotonic() + start_timeout_s
            last_told = 0.0
            last_state_t = time.monotonic()
            timeout_s = options.timeout_s
            while True:
                events = poll(0.1)
                now = time.monotonic()
                for ev in events:
                    if isinstance(ev, RobotMessage) and ev.is_program_error:
                        raise URError(f"the controller refused the program: {ev.describe()}"
                                      f"{'; the program was stopped' if started else '; it did not start'}")
                states = [ev for ev in events if isinstance(ev, RobotState)]
                if states:
                    last_state_t = now
                for ev in states:
                    if ev.stopped_by_safety:
                        done = progress.k
                        raise URError(f"{ev.safety_text()} at {now - (started or now):.1f} s into the program, "
                                      f"near trajectory point {done}/{progress.n}: the program was stopped")
                    if started is None and ev.program_running:
                        started = now
                        write("# program running")
                        tell(0.0, "program running")
                    if started is not None:
                        run.t.append(now - started)
                        run.force.append(ev.tcp_force_n or (math.nan,) * 6)
                        run.pose.append(ev.tcp_pose or (math.nan,) * 6)
                        run.running.append(int(ev.program_running))
                        k = progress.update(ev.tcp_pose)
                        if now - last_told >= 0.5:
                            last_told = now
                            f = "" if ev.tcp_force_n is None else f", {_norm3(ev.tcp_force_n):.1f} N"
                            tell(k / max(progress.n - 1, 1), f"{k}/{progress.n} points{f}")
                        if not ev.program_running:
                            write(f"# program ended after {now - started:.3f} s")
                            tell(1.0, "program ended")
                            return run
                if started is None and now > deadline:
                    raise URError(f"the program did not start within {start_timeout_s:g} s (no error reported: "
                                  f"is the robot in remote control?); stop sent")
                if now - last_state_t > state_timeout_s:
                    raise URError(f"no state from the controller for {state_timeout_s:g} s: the program was "
                                  f"stopped")
                if timeout_s is not None and now - t_start > timeout_s:
                    raise URError(f"backend 'ur' timed out after {timeout_s:g} s: the program was stopped")
        except BaseException as exc:
            if sent:
                why = ("interrupted" if isinstance(exc, KeyboardInterrupt)
                       else f"stop requested: {options.stop.reason or 'stop'}" if isinstance(exc, URStopped)
                       else "failure")
                write(f"! stopping the program ({why}: {' '.join(str(exc).split()) or type(exc).__name__})")
                stop_program(addr, write)
            raise
        finally:
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)
            for s in streams:
                s.close()
            if fh is not None:
                fh.close()

    def _summary(self, plan: "Plan", run: _Run) -> dict[str, float]:
        out: dict[str, float] = {"states_received": float(run.states), "messages_received": float(run.messages)}
        if run.t:
            out["duration_s"] = float(run.t[-1])
        force = np.asarray(run.force, dtype=float).reshape(-1, 6)
        mag = np.linalg.norm(force[:, :3], axis=1)
        target = float(plan.recipe.process.force_n)
        contact = mag[np.isfinite(mag) & (mag >= CONTACT_FRACTION * target)] if target > 0 else mag[:0]
        out["contact_samples"] = float(contact.size)
        if contact.size:
            out.update(force_mean_n=float(contact.mean()), force_std_n=float(contact.std()),
                       force_pp_n=float(contact.max() - contact.min()),
                       force_max_abs_error_n=float(np.max(np.abs(contact - target))))
        return out

    @staticmethod
    def _trace(run: _Run) -> dict[str, Any]:
        if not run.t:
            return {}
        f = np.asarray(run.force, dtype=float).reshape(-1, 6)
        p = np.asarray(run.pose, dtype=float).reshape(-1, 6)
        return {"t_s": np.asarray(run.t), "fx_n": f[:, 0], "fy_n": f[:, 1], "fz_n": f[:, 2],
                "force_n": np.linalg.norm(f[:, :3], axis=1), "x_mm": p[:, 0] * 1000.0, "y_mm": p[:, 1] * 1000.0,
                "z_mm": p[:, 2] * 1000.0, "program_running": np.asarray(run.running, dtype=float)}
