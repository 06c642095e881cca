"""G-code (RS-274) from a trajectory (seed 004: G-code as the bridge to a machine), and its reading back.

Two dialects (``output.dialect``):

* ``linuxcnc`` (default): the program between ``%`` lines; accepted by
  LinuxCNC's standalone ``rs274`` interpreter.
* ``grbl``: no ``%`` (grbl answers it with ``error:1`` when another sender
  streams the file), X Y Z only (five-axis is refused when writing), every
  line under 80 characters (grbl's line buffer).

The program: comments naming the job, the feed convention and the duration
the plan expects; the modal header ``G21 G90 G94 G17`` (mm, absolute, feed
per minute, xy plane); the path mode the plan assumed; the spindle on
(``M3 S`` from ``process.removal.spindle_rpm``); a rapid to the safe height
and over the first point; a G1 plunge at ``output.plunge_feed_mm_s``; one G1
per trajectory sample; a rapid retract, ``M5`` and ``M2``.

Feed: F is the programmed (cruise) feed of the moves, the planned feed
``trajectory.meta["feed_mm_s"]`` (the recipe's, lowered on curves) rounded
down to 0.1 mm/min, written only when it changes by more than
``TOL.feed_mm_s``: the controller's own acceleration does the ramps, as the
plan's time law did, so its junctions and cruise follow the planned feed.

Corners: where the plan stops (its speed is zero at a sample, or
``motion.corner: stop`` at a move's end) the program stops too: in LinuxCNC
the move ending there is written in exact-stop mode ``G61.1`` and blending
``G64 P<chord tolerance>`` resumes on the next move; grbl (whose only path
mode blends by its junction deviation ``$11``) gets a ``G4 P0`` after the
move, which empties its planner.  ``corner: blend`` is ``G64 P<tol>`` with the
deviation the plan assumed for its junctions.

Five-axis (``output.five_axis``, linuxcnc only): A and B from the tool axis
with the head convention ``spindle = Rx(A) Ry(B) (0, 0, 1)`` (spindle
pointing from the part to the tool, i.e. minus the tool z axis), i.e.
``B = asin(dx)``, ``A = atan2(-dy, dz)``, unwrapped; feed in G93 inverse time
(F = 1/minutes of each move from the plan's time law, on every G1), because
with rotary axes G94's F counts XYZ only: there the plan's ramps are in the
program, and the header says so.

Text taken from the recipe (its name) goes only into comments and is
sanitised: anything but letters, digits, space and ``_ . , : + - = / #`` is
replaced, so a newline, ``%``, ``(``, ``)`` or ``;`` cannot start a G-code line.
"""

from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InputError
from ..tolerances import TOL
from ..units import S_PER_MIN
from .gcode_read import ProgramMoves, move_arrays

if TYPE_CHECKING:  # pragma: no cover
    from ..recipe import Recipe
    from ..trajectory.model import Trajectory

__all__ = ["DIALECTS", "LINE_MAX_CHARS", "gcode_program", "write_gcode", "program_moves", "program_move_arrays", "ProgramMoves", "sanitize_comment",
           "stop_samples", "tool_axis_ab_deg", "cruise_feed_mm_s"]

#: the dialects ``output.dialect`` takes
DIALECTS = ("linuxcnc", "grbl")
#: grbl's line buffer holds 80 characters, the newline included
LINE_MAX_CHARS = 79

_UNSAFE = re.compile(r"[^A-Za-z0-9 _.,:+\-=/#]")


def sanitize_comment(text: object, max_len: int = 120) -> str:
    """Text safe inside a G-code ``( ... )`` comment: one line, no parentheses, ``;`` or ``%``."""
    s = _UNSAFE.sub("_", str(text))
    s = " ".join(s.split())
    return s[:max_len]


def _comments(text: str, width: int = LINE_MAX_CHARS) -> list[str]:
    """``text`` (already sanitised) as ``( ... )`` lines of at most ``width`` characters, broken at spaces."""
    room = width - 2
    out: list[str] = []
    line = ""
    for word in text.split():
        if line and len(line) + 1 + len(word) <= room:
            line = f"{line} {word}"
            continue
        if len(word) > room:  # a word longer than a line fills this line and goes on in the next ones
            if line:
                cut = max(room - len(line) - 1, 0)
                line, word = (f"{line} {word[:cut]}" if cut else line), word[cut:]
                out.append(f"({line})")
            while len(word) > room:
                out.append(f"({word[:room]})")
                word = word[room:]
            line = word
            continue
        if line:
            out.append(f"({line})")
        line = word
    if line:
        out.append(f"({line})")
    return out


def _fmt(v: float, decimals: int) -> str:
    s = f"{v:.{decimals}f}"
    if s.lstrip("-").strip("0.") == "":
        s = f"{0.0:.{decimals}f}"
    return s


def _f_mm_min(feed_mm_s: float) -> float:
    """A feed as the F of G94 [mm/min], rounded down to 0.1 (never above the feed), at least 0.1."""
    return max(math.floor(feed_mm_s * S_PER_MIN * 10 + TOL.round_slack) / 10, 0.1)


def tool_axis_ab_deg(quats_wxyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A and B [deg] of the spindle direction (minus the tool z axis), unwrapped along the path."""
    from ..trajectory.orientation import quat_to_matrix

    d = -quat_to_matrix(quats_wxyz)[:, :, 2]
    b = np.arcsin(np.clip(d[:, 0], -1.0, 1.0))
    a = np.unwrap(np.arctan2(-d[:, 1], d[:, 2]))
    return np.degrees(a), np.degrees(b)


def cruise_feed_mm_s(trajectory: "Trajectory", recipe: "Recipe") -> float:
    """The programmed (cruise) feed of the moves [mm/s].

    The plan's (``meta["feed_mm_s"]``: the recipe's feed, lowered on curves);
    for a trajectory without it (read from a file, built by hand) its largest
    speed, else the recipe's ``motion.feed_mm_s``.
    """
    if "feed_mm_s" in trajectory.meta:
        return float(trajectory.meta["feed_mm_s"])
    top = float(np.max(trajectory.feed_mm_s)) if trajectory.n else 0.0
    return top if top > 0 else float(recipe.motion.feed_mm_s)


def stop_samples(trajectory: "Trajectory", corner: str | None = None) -> np.ndarray:
    """(n,) bool: the samples where the plan stops.

    Its speed is zero there, or (``corner == "stop"``, default the
    trajectory's ``meta["corner"]``) a move starts there; the last sample
    always (the plan ends at rest).
    """
    n = trajectory.n
    corner = corner if corner is not None else str(trajectory.meta.get("corner", ""))
    stop = np.asarray(trajectory.feed_mm_s, float) == 0.0
    if corner == "stop" and n > 1:
        seg = np.asarray(trajectory.segment)
        stop[1:] |= seg[1:] != seg[:-1]
    if n:
        stop[-1] = True
    return stop


def _move_lines(p: np.ndarray, t: np.ndarray, idx: np.ndarray, stop_line: np.ndarray, cruise: float, dec: int,
                grbl: bool, blend: str, a_deg: np.ndarray | None, b_deg: np.ndarray | None) -> str:
    """The G1 lines of the kept samples ``idx[1:]``, built a whole column at a time (no trailing newline).

    ``stop_line`` (len(idx),) marks the lines the plan stops at; the plunge (line 0) is a stop.
    LinuxCNC: ``G61.1`` on a stop's line, the blending mode again on the line after one;
    grbl: a ``G4 P0`` line after a stop.  Three-axis: F (the cruise feed, mm/min) on the first
    line only; five-axis: A B and the G93 inverse-time F on every line.  Byte for byte what
    :func:`_fmt` writes value by value.
    """
    from .fixedfmt import HAVE_COMPILED, const_block, join_rows, text_block

    sel = idx[1:]
    m = len(sel)
    if m == 0:
        return ""
    stop = stop_line[1:]
    prev_stop = stop_line[:-1].copy()
    prev_stop[0] = True
    if HAVE_COMPILED:
        return _move_lines_compiled(p, t, idx, stop, prev_stop, cruise, dec, grbl, blend, a_deg, b_deg)
    if grbl:
        prefix = np.zeros((m, 0), np.uint8)
        suffix = text_block(["", "\nG4 P0"])[stop.astype(np.intp)]
    else:
        choice = np.where(stop, 1, np.where(prev_stop, 2, 0))
        prefix = text_block(["", "G61.1 ", blend + " "])[choice]
        suffix = np.zeros((m, 0), np.uint8)
    blocks = [prefix, const_block("G1 X", m), _fmt_block(p[sel, 0], dec), const_block(" Y", m),
              _fmt_block(p[sel, 1], dec), const_block(" Z", m), _fmt_block(p[sel, 2], dec)]
    if a_deg is not None and b_deg is not None:
        blocks += [const_block(" A", m), _fmt_block(a_deg[sel], 3), const_block(" B", m), _fmt_block(b_deg[sel], 3),
                   const_block(" F", m), _fmt_block(_inverse_time_f(p, t, idx, cruise), 3)]
    else:
        blocks.append(text_block(["", f" F{_fmt(_f_mm_min(cruise), 1)}"])[(np.arange(m) == 0).astype(np.intp)])
    blocks.append(suffix)
    return join_rows(blocks, sep="", end="\n")[:-1].decode("ascii")


def _inverse_time_f(p: np.ndarray, t: np.ndarray, idx: np.ndarray, cruise: float) -> np.ndarray:
    """G93's F of the moves to the kept samples ``idx[1:]``: 1/minutes of each move in the plan's time law
    (a move of no duration from its length at the cruise feed, at least TOL.inverse_time_s)."""
    sel, prev = idx[1:], idx[:-1]
    dt = t[sel] - t[prev]
    bad = ~(dt > 0)
    if bad.any():
        dist = np.linalg.norm(p[sel[bad]] - p[prev[bad]], axis=1)
        dt[bad] = np.maximum(dist / cruise, TOL.inverse_time_s)
    return S_PER_MIN / dt


def _move_lines_compiled(p: np.ndarray, t: np.ndarray, idx: np.ndarray, stop: np.ndarray, prev_stop: np.ndarray,
                         cruise: float, dec: int, grbl: bool, blend: str, a_deg: np.ndarray | None,
                         b_deg: np.ndarray | None) -> str:
    """:func:`_move_lines` by the compiled formatter (:func:`finplan.program.fixedfmt.compiled_words`): the
    same lines, byte for byte."""
    from .fixedfmt import compiled_words

    sel = idx[1:]
    m = len(sel)
    cols = [p[sel, 0], p[sel, 1], p[sel, 2]]
    decs = [dec, dec, dec]
    words = ["G1 X", " Y", " Z"]
    if grbl:
        leads, lead_index = [""], np.zeros(m, np.uint8)
    else:
        leads = ["", "G61.1 ", blend + " "]
        lead_index = np.where(stop, 1, np.where(prev_stop, 2, 0)).astype(np.uint8)
    first = (np.arange(m) == 0).astype(np.uint8)
    if a_deg is not None and b_deg is not None:
        cols += [a_deg[sel], b_deg[sel], _inverse_time_f(p, t, idx, cruise)]
        decs += [3, 3, 3]
        words += [" A", " B", " F"]
        tails, tail_index = ["", "\nG4 P0"], stop.astype(np.uint8) if grbl else np.zeros(m, np.uint8)
    else:  # three-axis: the cruise F on the first line only, before a stop's G4 P0
        feed = f" F{_fmt(_f_mm_min(cruise), 1)}"
        tails = ["", "\nG4 P0", feed, feed + "\nG4 P0"]
        tail_index = 2 * first + (stop.astype(np.uint8) if grbl else 0)
    text = compiled_words(cols, decs, words, lead_index, leads, tail_index.astype(np.uint8), tails)
    return text[:-1].decode("ascii")


def _fmt_block(v: np.ndarray, decimals: int) -> np.ndarray:
    """:func:`_fmt` of every value of ``v`` as a NUL-padded byte block (a value that rounds to zero has no ``-``)."""
    from .fixedfmt import fixed_block

    return fixed_block(v, decimals, nan="nan", signed_zero=False)


def gcode_program(trajectory: "Trajectory", recipe: "Recipe") -> str:
    """The G-code program of a trajectory, in the recipe's ``output.dialect``.

    Parameters
    ----------
    trajectory : the planned trajectory (points [mm], times [s], orientations, feed [mm/s]).
    recipe : its recipe (``name``, ``motion``, ``process.removal.spindle_rpm``, ``output``).

    Returns
    -------
    The program text, lines ending in ``\\n``.

    Raises :class:`~finplan.errors.InputError` for what the dialect cannot
    express (five-axis for grbl, a line over grbl's 79 characters).
    """
    from .. import __version__

    out = recipe.output
    dialect = str(getattr(out, "dialect", "linuxcnc"))
    grbl = dialect == "grbl"
    dec = int(out.decimals)
    five = bool(out.five_axis)
    if grbl and five:
        raise InputError(f"{recipe.source}: output.five_axis: grbl has no A or B axis; write a three-axis "
                         f"program (output.five_axis: false) or use output.dialect: linuxcnc")
    p = np.asarray(trajectory.points_mm, float)
    t = np.asarray(trajectory.t_s, float)
    if not len(p):
        raise InputError(f"{recipe.source}: the trajectory has no points: no program to write")
    cruise = cruise_feed_mm_s(trajectory, recipe)
    plunge = min(float(getattr(out, "plunge_feed_mm_s", cruise)), cruise)
    corner = str(trajectory.meta.get("corner", recipe.motion.corner))
    tol_mm = float(trajectory.meta.get("chord_tol_mm", recipe.path.chord_tol_mm))
    hybrid = getattr(recipe.machine, "kinematics", "cartesian") == "hybrid-bonnet"
    if hybrid:  # seed 004's machine: X Y Z the bonnet's centre, A B the head's joints (kinematics/hybrid.py)
        from ..kinematics.hybrid import gcode_axes

        if not five:
            raise InputError(f"{recipe.source}: machine.kinematics hybrid-bonnet: the program must command the "
                             f"head (output.five_axis: true)")
        p, a_deg, b_deg = gcode_axes(trajectory, recipe)
    else:
        a_deg, b_deg = tool_axis_ab_deg(trajectory.quats_wxyz) if five else (None, None)
    # drop samples that write the same line as the previous one; a dropped stop stops its line
    key = np.round(p, dec)
    if five:
        key = np.column_stack([key, np.round(a_deg, 3), np.round(b_deg, 3)])
    keep = np.r_[True, np.any(np.diff(key, axis=0) != 0, axis=1)]
    idx = np.flatnonzero(keep)
    stop_line = np.zeros(len(idx), dtype=bool)
    np.logical_or.at(stop_line, np.cumsum(keep) - 1, stop_samples(trajectory, corner))
    n_stops = int(stop_line[1:-1].sum())
    safe_z = float(p[:, 2].max()) + float(out.safe_height_mm)
    rpm = float(recipe.process.removal.spindle_rpm)
    blend = f"G64 P{_fmt(tol_mm, dec)}"

    head = [f"finplan program: {sanitize_comment(recipe.name)}",
            f"pattern {sanitize_comment(trajectory.meta.get('pattern', 'path'))}, {len(idx)} points, "
            f"{trajectory.length_mm:.3f} mm, {trajectory.duration_s:.3f} s planned",
            f"finplan {sanitize_comment(__version__)}, dialect {dialect}, units mm"]
    if five:
        head.append("feed G93 inverse time: each F is 1/minutes of its block in the plan's time law, "
                    "so the plan's ramps are in the program, A B from the tool axis")
    else:
        head.append(f"feed mm/min: F is the programmed cruise feed {_fmt(_f_mm_min(cruise), 1)}, "
                    f"the controller's acceleration does the ramps")
    if hybrid:
        head.append("machine hybrid-bonnet: X Y Z the bonnet centre in the part frame, which the controller's "
                    "kinematics maps to the three actuators by seed 004 eq. 1-8, A B the head joints by eq. 9-10")
    head.append(f"expected duration {trajectory.duration_s:.3f} s: the plan at "
                f"{recipe.motion.accel_mm_s2:g} mm/s^2 {recipe.motion.profile}, corner {corner}")
    if grbl:
        head.append(f"corners: G4 P0 at the {n_stops} planned stop{'s' * (n_stops != 1)}, grbl blends the other junctions by "
                    f"its junction deviation $11, the plan assumed {tol_mm:g} mm")
    else:
        head.append(f"corners: G61.1 exact stop at the {n_stops} planned stop{'s' * (n_stops != 1)}, "
                    f"{blend} blending elsewhere")
    head.append(f"spindle M3 S{rpm:.0f} rpm from process.removal.spindle_rpm" if rpm >= 0.5
                else "spindle off: process.removal.spindle_rpm is 0")
    assert not any(set("();%") & set(text) for text in head)  # nothing in a comment can end it
    lines = [] if grbl else ["%"]
    for text in head:
        lines += _comments(text, LINE_MAX_CHARS if grbl else 120)
    lines.append("G21 G90 G94 G17")
    if not grbl:
        lines.append(blend)
    x0, y0, z0 = p[0]
    lines.append(f"G0 Z{_fmt(safe_z, dec)}")
    if five:
        lines.append(f"G0 X{_fmt(x0, dec)} Y{_fmt(y0, dec)} A{_fmt(a_deg[0], 3)} B{_fmt(b_deg[0], 3)}")
    else:
        lines.append(f"G0 X{_fmt(x0, dec)} Y{_fmt(y0, dec)}")
    if rpm >= 0.5:
        lines.append(f"M3 S{rpm:.0f}")

    def move(words: str, stop: bool, after_stop: bool) -> None:
        if grbl:
            lines.append(words)
            if stop:
                lines.append("G4 P0")
            return
        mode = "G61.1 " if stop else (blend + " " if after_stop else "")
        lines.append(mode + words)

    # the plunge ends on the part at rest: a stop
    if five:
        lines.append("G93")
        dt_min = max(abs(safe_z - z0) / plunge, TOL.inverse_time_s) / S_PER_MIN
        move(f"G1 Z{_fmt(z0, dec)} F{_fmt(1.0 / dt_min, 3)}", True, False)
    else:
        move(f"G1 Z{_fmt(z0, dec)} F{_fmt(_f_mm_min(plunge), 1)}", True, False)
    body = _move_lines(p, t, idx, stop_line, cruise, dec, grbl, blend, a_deg, b_deg)
    if body:
        lines.append(body)
    if five:
        lines.append("G94")
    lines.append(f"G0 Z{_fmt(safe_z, dec)}")
    if rpm >= 0.5:
        lines.append("M5")
    lines.append("M2")
    if not grbl:
        lines.append("%")
    if grbl and max(map(len, "\n".join(lines).split("\n"))) > LINE_MAX_CHARS:
        for number, line in enumerate("\n".join(lines).split("\n"), start=1):
            if len(line) > LINE_MAX_CHARS:
                raise InputError(f"{recipe.source}: output.dialect grbl: program line {number} has {len(line)} "
                                 f"characters, grbl takes at most {LINE_MAX_CHARS} (lower output.decimals "
                                 f"{dec}): {line[:40]}...")
    return "\n".join(lines) + "\n"


def write_gcode(trajectory: "Trajectory", recipe: "Recipe", path) -> None:
    """Write :func:`gcode_program` to ``path`` atomically, or to ``path`` if it is an open text stream.

    The program passes the limits gate (:func:`finplan.limits.enforce_trajectory`, which reads the program
    back): a LimitError writes nothing; no ``machine:`` limits warns.  To a file, the text is written to the
    temporary file on a second thread while the gate runs on this one; the file takes ``path``'s name only
    after both ended well (a failed gate leaves ``path`` as it was); to a device or a pipe, nothing before
    the gate passed (:func:`finplan.fileio.write_beside_gate`).
    """
    from ..limits import enforce_trajectory
    from .poses import is_text_stream

    text = gcode_program(trajectory, recipe)

    def gate() -> None:
        enforce_trajectory(trajectory, recipe, program=text)

    if is_text_stream(path):
        gate()
        path.write(text)
        return
    from ..fileio import write_beside_gate

    write_beside_gate(path, "w", lambda fh: fh.write(text), gate)


def write_program_text(text: str, path) -> None:
    """Write a program's text to ``path`` atomically, or to ``path`` if it is an open text stream."""
    from ..fileio import write_text_atomic
    from .poses import is_text_stream

    if is_text_stream(path):
        path.write(text)
        return
    write_text_atomic(path, text)


def program_moves(text: str) -> list[dict[str, Any]]:
    """The moves of a program: ``{line, motion, xyz_mm, feed_mm_s, relative}`` per G0/G1/G2/G3 block with an axis word.

    Tracks the modal state (motion mode, G90/G91, G20/G21, G93/G94, F) as a
    controller does.  ``feed_mm_s`` is None for rapids; F is mm/min
    (:data:`~finplan.units.S_PER_MIN`), or blocks per minute under G93.
    The dict view of :func:`program_move_arrays`.
    """
    mv = program_move_arrays(text)
    feeds = [f if fed else None for f, fed in zip(mv.feed_mm_s.tolist(), mv.fed.tolist())]
    return [{"line": ln, "motion": m, "xyz_mm": tuple(p), "feed_mm_s": f, "relative": r}
            for ln, m, p, f, r in zip(mv.line.tolist(), mv.motion.tolist(), mv.xyz_mm.tolist(), feeds,
                                      mv.relative.tolist())]


def program_move_arrays(text: str) -> ProgramMoves:
    """:func:`program_moves` as whole arrays: :func:`finplan.program.gcode_read.move_arrays`, the one
    G-code reader's view for the limits gate (the same tokeniser and modal carry as
    :func:`~finplan.program.gcode_read.parse_gcode`, never refusing)."""
    return move_arrays(text)
