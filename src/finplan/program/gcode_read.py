"""Read a G-code (RS-274) program as moves and a polyline: the reading half of seed 004's G-code bridge.

What is read (the subset LinuxCNC's ``rs274`` interprets the same way, and all
that :mod:`finplan.program.gcode` writes):

* motion ``G0 G1 G2 G3`` in the planes ``G17 G18 G19``, arcs by centre offsets
  ``I J K`` (incremental, from the start) or by radius ``R`` (positive: the
  short arc, negative: the long one), helical when the third axis moves;
* ``G90 G91`` (absolute / incremental), ``G20 G21`` (inch / mm), ``G93 G94``
  (inverse time / units per minute), ``G91.1`` (incremental arc centres, the
  default), ``F``, ``S`` with ``M3 M4 M5``, the end
  ``M2 M30`` and the ``%`` delimiters, the rotary ``A B`` axes [deg] of the
  five-axis programs finplan writes, ``N`` line numbers, ``( )`` and ``;``
  comments, the path modes ``G61 G61.1 G64 [P tol]`` and the dwell ``G4 P s``.

Anything else is refused with the line and the word (:class:`InputError`):
tool changes, canned cycles, parameters ``#``, O-word subroutines and
expressions, offsets, cutter compensation, other axes.  With ``lenient=True``
the words that cannot change where the tool goes (``T``, ``M6``, coolant
``M7 M8 M9``, pauses ``M0 M1``, the cancels ``G40 G49 G80`` and ``G54``) are
skipped with a warning each; the others are still refused.

The interpreter follows ``rs274``'s conventions: the program starts at the
origin in G21 G90 G94 G17; a unit change keeps the physical feed; a change of
feed mode clears the feed (a G1 then needs a new F); under G93 every feed
move needs its own F (the move takes 1/F minutes) and its canonical feed is
F times its length (XYZ, or the rotary length of a purely rotary move);
words act in the order of rs274's execution (F before a G20/G21 of its own
line, so it is in the units in effect before that line; units and distance
mode before the motion of their line; a dwell before the motion of its line);
the program ends at ``M2``/``M30`` or at the closing ``%``.

One reader: :func:`move_arrays` is the never-refusing view of the same text
that :func:`finplan.limits.check_program` checks every move of (through
:func:`finplan.program.gcode.program_move_arrays`): the same tokeniser
(:func:`scan_words`) and the same modal carry (forward fills over the lines,
incremental words summed in order from the last absolute one by
:func:`_carry_axis`) as :func:`parse_gcode`, with its own reading rules (it
reads only G X Y Z F and passes over the rest).

Speed: the text is tokenised by array operations on its bytes (a window of
bytes after every letter gives its number) and the modal state is carried with
numpy (forward fills and running sums over the lines), so there is no Python
loop per line.
"""

from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from .._types import BoolArray, FloatArray, IntArray
from ..errors import FinplanWarning, InputError
from ..geometry.base import MAX_COORD_MM
from ..tolerances import TINY, TOL
from ..units import S_PER_MIN

__all__ = ["GcodeProgram", "GcodeWarning", "PROGRAM_EXTENSIONS", "ProgramMoves", "ProgramPolyline", "move_arrays",
           "parse_gcode", "check_polyline_points", "polyline_point_count", "read_gcode", "scan_words"]

#: file extensions read as G-code programs
PROGRAM_EXTENSIONS = (".ngc", ".nc", ".gcode")
MM_PER_INCH = 25.4
#: radius mismatch of an I J K arc (start and end radii) that is refused: this much [mm] ...
ARC_RADIUS_MM = 0.005
#: ... and this fraction of the radius (both exceeded), LinuxCNC's own check
ARC_RADIUS_REL = 0.001
#: a G code's number must be within this of a tenth (G61.1, not G61.13)
G_DECIMAL = 0.001

# word letters: those read, and those refused with a reason
_AXES = "XYZAB"
_READ = "GMXYZABIJKRFSPN"
_WHY = {"T": "tool selection", "O": "O-word subroutines and flow control", "H": "tool length offsets",
        "D": "cutter compensation", "Q": "canned cycle words", "L": "canned cycle repeats and G10",
        "C": "the C axis", "U": "the U axis", "V": "the V axis", "W": "the W axis", "E": "extruder words"}
_LENIENT_LETTERS = {"T"}
#: G codes (times 10) read, by modal group
_G_GROUP = {0: "motion", 10: "motion", 20: "motion", 30: "motion", 170: "plane", 180: "plane", 190: "plane",
            200: "units", 210: "units", 900: "distance", 910: "distance", 930: "feed", 940: "feed",
            610: "path", 611: "path", 640: "path", 40: "dwell", 911: "arcdistance"}
#: G codes (times 10) skipped with a warning under lenient: they cancel modes this reader never sets
_G_LENIENT = {400: "G40 cutter compensation off", 490: "G49 tool length offset off",
              800: "G80 canned cycle off", 540: "G54 the first work offset"}
_G_WHY = {280: "G28 return home", 300: "G30 return home", 920: "G92 offsets", 921: "G92.1", 922: "G92.2",
          923: "G92.3", 430: "G43 tool length offset", 410: "G41 cutter compensation", 420: "G42 cutter compensation",
          100: "G10 data setting", 530: "G53 machine coordinates", 50: "G5 splines", 51: "G5.1 splines",
          70: "G7 lathe diameter mode", 80: "G8 lathe radius mode", 330: "G33 threading", 381: "G38.x probing",
          382: "G38.2 probing", 383: "G38.3 probing", 384: "G38.4 probing", 385: "G38.5 probing",
          901: "G90.1 absolute arc centres", 950: "G95 feed per revolution",
          960: "G96 constant surface speed", 970: "G97", 980: "G98", 990: "G99", 521: "G52", 520: "G52 offsets"}
_M_LENIENT = {0: "M0 pause", 10: "M1 optional pause", 60: "M6 tool change", 70: "M7 coolant", 80: "M8 coolant",
              90: "M9 coolant off"}
_M_READ = {20: "end", 300: "end", 30: "spindle", 40: "spindle", 50: "spindle"}
_MOTION_CODE = {0: 0, 10: 1, 20: 2, 30: 3}
# plane -> indices of (first, second, axis) as rs274's ARC_FEED orders them
_PLANE_AXES = {17: (0, 1, 2), 18: (2, 0, 1), 19: (1, 2, 0)}
_OFFSET_LETTER = "IJK"

_TOKEN = re.compile(r"([A-Z])([+\-]?(?:\d+\.?\d*|\.\d+))|(\n)|(.)")
_PAREN = re.compile(r"\([^()\n]*\)")
_SEMI = re.compile(r";[^\n]*")
_SPACE = re.compile(r"[ \t\r\f\v]+")


class GcodeWarning(FinplanWarning):
    """A word of a G-code program that ``lenient`` reading skipped."""


@dataclass(frozen=True)
class GcodeProgram:
    """A program's moves (one per motion block) and what the interpreter carried to them.

    Attributes (k moves; lengths in mm, angles in degrees, whatever the program's units)
    ----------
    line : (k,) int - 1-based line of the block in the file.
    motion : (k,) int - 0 rapid, 1 line, 2 clockwise arc, 3 counter-clockwise arc.
    start_mm, end_mm : (k, 3) float - XYZ at the start and end of the move [mm].
    start_ab_deg, end_ab_deg : (k, 2) float - A and B at the start and end [deg].
    centre_mm : (k, 3) float - the arc's centre (its axis coordinate: the start's), NaN for lines [mm].
    plane : (k,) int - 17, 18 or 19.
    feed_mm_min : (k,) float - the canonical feed (rs274's SET_FEED_RATE in mm/min: F under G94, F
        times the move's length under G93), NaN for rapids [mm/min].
    duration_s : (k,) float - the move's time at its feed (1/F minutes under G93), NaN for rapids [s].
    inverse_time : (k,) bool - the move was fed in G93.
    exact_stop : (k,) bool - the move ends in a stop (G61 or G61.1 in effect).
    blend_tol_mm : (k,) float - G64 P tolerance in effect, NaN without one [mm].
    dwell_before_s : (k,) float - G4 dwell at the move's start (a dwell after the last move is
        ``dwell_end_s``) [s].
    spindle_rpm : (k,) float - spindle speed during the move (0: off) [rev/min].
    warnings : what lenient reading skipped, one line each.
    source : the file name (for messages).
    """

    line: IntArray
    motion: IntArray
    start_mm: FloatArray
    end_mm: FloatArray
    start_ab_deg: FloatArray
    end_ab_deg: FloatArray
    centre_mm: FloatArray
    plane: IntArray
    feed_mm_min: FloatArray
    duration_s: FloatArray
    inverse_time: BoolArray
    exact_stop: BoolArray
    blend_tol_mm: FloatArray
    dwell_before_s: FloatArray
    spindle_rpm: FloatArray
    dwell_end_s: float = 0.0
    uses_ab: bool = False
    warnings: tuple[str, ...] = ()
    source: str = "<program>"
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n_moves(self) -> int:
        return int(self.line.shape[0])

    @property
    def length_mm(self) -> FloatArray:
        """(k,) XYZ length of each move (helical for arcs) [mm]."""
        return _move_lengths(self)

    def polyline(self, chord_tol_mm: float, max_points: int | None = None) -> "ProgramPolyline":
        """The moves as points: lines by their ends, arcs divided so no chord strays more than
        ``chord_tol_mm`` from the arc [mm].

        With ``max_points``, a tolerance that would divide the arcs into more points than that
        (:func:`polyline_point_count`, counted before any point is made) is refused with a
        :class:`~finplan.errors.PathError` naming ``path.chord_tol_mm``.
        """
        if max_points is not None:
            check_polyline_points(self, chord_tol_mm, max_points)
        return _polyline(self, chord_tol_mm)


@dataclass(frozen=True)
class ProgramPolyline:
    """A program as points: ``points_mm`` (n, 3) [mm], ``ab_deg`` (n, 2) [deg], ``move`` (n,) the move
    whose piece ends at each point (-1 for the start point), ``frac`` (n,) how far along its move [-]."""

    points_mm: FloatArray
    ab_deg: FloatArray
    move: IntArray
    frac: FloatArray


def parse_gcode(text: str, source: str = "<program>", lenient: bool = False) -> GcodeProgram:
    """Interpret a G-code program's text (see the module's docstring for what is read).

    Parameters
    ----------
    text : the program.
    source : its name in messages.
    lenient : skip (with a :class:`GcodeWarning`) the words that cannot change the path instead of
        refusing them.

    Raises :class:`InputError` naming the line and the word of anything not read.
    """
    body, after = _strip(text)
    warn: list[str] = []
    if after is not None:
        warn.append(f"{source}: line {after + 1}: text after the closing % is not run")
    letter, value, wline, n_lines, wpos, wstop = _tokenise(body, text, source)
    w_idx = np.arange(len(letter))

    def word_text(j: int) -> str:
        return body[int(wpos[w_idx[j]]):int(wstop[w_idx[j]])]

    huge = np.flatnonzero(~(np.abs(value) <= MAX_COORD_MM))  # also inf: 400 digits; nothing sane is larger
    if len(huge):
        j = int(huge[0])
        word = word_text(j)
        raise InputError(f"{source}: line {int(wline[j]) + 1}: {word[:24]}{'...' if len(word) > 24 else ''}: "
                         f"a number beyond +-{MAX_COORD_MM:.0e} is not supported")

    def refuse(j: int, why: str, lenient_ok: bool = False) -> None:
        msg = f"{source}: line {int(wline[j]) + 1}: {word_text(j)} ({why}) is not supported"
        if lenient_ok:
            if lenient:
                warn.append(f"{source}: line {int(wline[j]) + 1}: {word_text(j)} ({why}) skipped")
                return
            msg += "; --lenient (path.lenient: true) skips it with a warning"
        raise InputError(msg)

    # the end: the first M2 / M30 ends the program (its line still runs)
    is_m = letter == ord("M")
    m10 = np.round(value * 10).astype(np.int64)
    end_m = np.flatnonzero(is_m & ((m10 == 20) | (m10 == 300)))
    if len(end_m):
        last_line = int(wline[end_m[0]])
        after = np.flatnonzero(wline > last_line)
        if len(after):
            warn.append(f"{source}: line {int(wline[after[0]]) + 1}: words after M2/M30 are not run "
                        f"({len(np.unique(wline[after]))} lines)")
        keep = wline <= last_line
        letter, value, wline, m10, w_idx = letter[keep], value[keep], wline[keep], m10[keep], w_idx[keep]
        is_m = is_m[keep]
        n_lines = last_line + 1
    # unknown letters
    known = np.frombuffer(_READ.encode(), dtype=np.uint8)
    bad = np.flatnonzero(~np.isin(letter, known))
    drop = np.zeros(len(letter), dtype=bool)
    for j in bad:
        ch = chr(letter[j])
        refuse(int(j), _WHY.get(ch, f"the {ch} word"), ch in _LENIENT_LETTERS)
        drop[j] = True
    # G and M codes
    is_g = letter == ord("G")
    g10 = m10  # value * 10 rounded
    g_known = np.array(sorted(_G_GROUP))
    g_odd = is_g & ~(np.isin(g10, g_known) & (np.abs(value * 10 - g10) <= G_DECIMAL))
    for j in np.flatnonzero(g_odd):
        c = int(g10[j])
        if not math.isclose(value[j] * 10, c, abs_tol=G_DECIMAL) or c not in _G_GROUP:
            if c in _G_LENIENT:
                refuse(int(j), _G_LENIENT[c], True)
                drop[j] = True
                continue
            if 810 <= c <= 899 or c == 730 or c == 760:
                refuse(int(j), "canned cycles")
            refuse(int(j), _G_WHY.get(c, "this G code"))
    m_odd = is_m & ~np.isin(m10, np.array(sorted(_M_READ)))
    for j in np.flatnonzero(m_odd):
        c = int(m10[j])
        if c in _M_READ:
            continue
        if c in _M_LENIENT:
            refuse(int(j), _M_LENIENT[c], True)
            drop[j] = True
            continue
        refuse(int(j), "this M code")
    if drop.any():
        keep = ~drop
        letter, value, wline, g10, w_idx = letter[keep], value[keep], wline[keep], g10[keep], w_idx[keep]
        is_g, is_m = is_g[keep], is_m[keep]

    # per-line tables: one value per letter (words other than G and M once a line)
    def column(ch: str) -> FloatArray:
        sel = np.flatnonzero(letter == ord(ch))
        col = np.full(n_lines, np.nan)
        if len(sel):
            counts = np.bincount(wline[sel], minlength=n_lines)
            twice = np.flatnonzero(counts > 1)
            if len(twice):
                j = sel[np.flatnonzero(wline[sel] == twice[0])[1]]
                raise InputError(f"{source}: line {int(twice[0]) + 1}: two {ch} words on one line ({word_text(int(j))})")
            col[wline[sel]] = value[sel]
        return col

    cols = {ch: column(ch) for ch in "XYZABIJKRFSP"}

    def group_column(name: str, default: int) -> tuple[IntArray, IntArray]:
        """(given on the line or -1, carried modal value) per line of a G modal group."""
        codes = np.array([c for c, g in _G_GROUP.items() if g == name])
        sel = np.flatnonzero(is_g & np.isin(g10, codes))
        here = np.full(n_lines, -1, dtype=np.int64)
        if len(sel):
            counts = np.bincount(wline[sel], minlength=n_lines)
            twice = np.flatnonzero(counts > 1)
            if len(twice):
                js = sel[wline[sel] == twice[0]]
                raise InputError(f"{source}: line {int(twice[0]) + 1}: {word_text(int(js[0]))} and "
                                 f"{word_text(int(js[1]))} are in the same modal group ({name})")
            here[wline[sel]] = g10[sel]
        return here, _ffill(here, default)

    motion_here, motion10 = group_column("motion", -1)
    _, plane10 = group_column("plane", 170)
    _, units10 = group_column("units", 210)
    _, dist10 = group_column("distance", 900)
    feed_here, feed10 = group_column("feed", 940)
    path_here, path10 = group_column("path", 640)
    dwell_here, _ = group_column("dwell", -1)
    sel_m = np.flatnonzero(is_m)
    m_sp = sel_m[np.isin(m10[sel_m] if len(sel_m) else np.zeros(0, np.int64), [30, 40, 50])] if len(sel_m) else sel_m
    spindle_here = np.full(n_lines, -1, dtype=np.int64)
    if len(m_sp):
        counts = np.bincount(wline[m_sp], minlength=n_lines)
        if np.any(counts > 1):
            ln = int(np.flatnonzero(counts > 1)[0])
            raise InputError(f"{source}: line {ln + 1}: two spindle M codes in one block")
        spindle_here[wline[m_sp]] = m10[m_sp]
    spindle_on = _ffill(spindle_here, 50) != 50
    s_carry = _ffill_float(cols["S"], 0.0)
    rpm_line = np.where(spindle_on, s_carry, 0.0)

    inch = units10 == 200
    scale = np.where(inch, MM_PER_INCH, 1.0)
    absolute = dist10 == 900
    # P: the dwell's seconds (G4) or G64's tolerance; nowhere else
    p_col = cols["P"]
    p_lines = np.flatnonzero(~np.isnan(p_col))
    bad_p = p_lines[(dwell_here[p_lines] < 0) & (path_here[p_lines] != 640)]
    if len(bad_p):
        ln = int(bad_p[0])
        raise InputError(f"{source}: line {ln + 1}: P{_num(p_col[ln])} is read only with G4 (dwell) and G64 "
                         f"(blend tolerance); arc turns and other uses are not supported")
    if np.any(p_col[p_lines] < 0):
        ln = int(p_lines[np.flatnonzero(p_col[p_lines] < 0)[0]])
        raise InputError(f"{source}: line {ln + 1}: negative P{_num(p_col[ln])}")
    dwell_lines = np.flatnonzero(dwell_here >= 0)
    if len(dwell_lines) and np.any(np.isnan(p_col[dwell_lines])):
        ln = int(dwell_lines[np.flatnonzero(np.isnan(p_col[dwell_lines]))[0]])
        raise InputError(f"{source}: line {ln + 1}: G4 needs its dwell time as a P word")
    blend_here = np.where(path_here == 640, p_col * scale, np.nan)  # G61/G61.1, G64 without P: no tolerance
    set_at = np.maximum.accumulate(np.where(path_here >= 0, np.arange(n_lines), -1))
    blend_line = np.where(set_at >= 0, blend_here[np.maximum(set_at, 0)], np.nan)
    stop_line = path10 != 640

    # F: a physical feed [mm/min] converted in the units of its line; cleared by a change of feed mode
    f_col = cols["F"]
    if np.any(f_col[~np.isnan(f_col)] < 0):
        ln = int(np.flatnonzero(f_col < 0)[0])
        raise InputError(f"{source}: line {ln + 1}: negative feed F{_num(f_col[ln])}")
    epoch = np.cumsum(feed_here >= 0)  # G93 or G94 clears the feed (an F on its own line comes after it)
    inverse = feed10 == 930
    # rs274 sets F before the units of its own line change: F is in the units of the line before
    scale_before = np.r_[1.0, scale[:-1]]
    f_phys = np.where(inverse, f_col, f_col * scale_before)
    f_at = np.where(~np.isnan(f_col), np.arange(n_lines), -1)
    last_f = np.maximum.accumulate(f_at)
    ok_f = (last_f >= 0) & (epoch[np.maximum(last_f, 0)] == epoch)
    feed_line = np.where(ok_f, f_phys[np.maximum(last_f, 0)], 0.0)

    # the moves: lines with an axis word (arcs may have only offsets? no: rs274 wants an axis word)
    axis_given = np.zeros(n_lines, dtype=bool)
    for ch in _AXES:
        axis_given |= ~np.isnan(cols[ch])
    off_given = ~np.isnan(cols["I"]) | ~np.isnan(cols["J"]) | ~np.isnan(cols["K"]) | ~np.isnan(cols["R"])
    moving = axis_given
    no_motion = moving & (motion10 < 0)
    if no_motion.any():
        ln = int(np.flatnonzero(no_motion)[0])
        raise InputError(f"{source}: line {ln + 1}: axis words with no motion mode (G0, G1, G2 or G3) in effect")
    motion_of = np.where(motion10 >= 0, motion10 // 10, -1)
    stray_off = off_given & ~(moving & ((motion_of == 2) | (motion_of == 3)))
    if stray_off.any():
        ln = int(np.flatnonzero(stray_off)[0])
        raise InputError(f"{source}: line {ln + 1}: I, J, K or R words outside an arc move (G2/G3 with an axis word)")
    mv = np.flatnonzero(moving)
    if not len(mv):
        raise InputError(f"{source}: the program has no moves")
    feed_moves = mv[motion_of[mv] > 0]
    if inverse.any():
        need = feed_moves[inverse[feed_moves] & np.isnan(f_col[feed_moves])]
        if len(need):
            ln = int(need[0])
            raise InputError(f"{source}: line {ln + 1}: G93 inverse time needs an F word on every feed move")
    zero_f = feed_moves[feed_line[feed_moves] <= 0]
    if len(zero_f):
        ln = int(zero_f[0])
        raise InputError(f"{source}: line {ln + 1}: G{motion_of[ln]} with no feed rate (F) in effect")

    # positions after every line [mm, deg]: absolute words set, incremental words add
    # (incremental words summed one after the other from the last absolute one, as rs274 does: the
    # carry of move_arrays too)
    pos = np.zeros((n_lines, 5))
    for a, ch in enumerate(_AXES):
        pos[:, a] = _carry_axis(cols[ch] * (scale if a < 3 else 1.0), absolute, 0.0)
    end = pos[mv]
    start = np.vstack([np.zeros((1, 5)), pos[mv[:-1]]])  # the position after the previous move's line
    # (a line without axis words moves nothing, so the previous move's end is the position before mv)
    k = len(mv)
    mot = motion_of[mv]
    plane = plane10[mv] // 10
    centre = np.full((k, 3), np.nan)
    arcs = np.flatnonzero(mot >= 2)
    if len(arcs):
        centre[arcs] = _arc_centres(source, mv[arcs] + 1, start[arcs, :3], end[arcs, :3], mot[arcs], plane[arcs],
                                    cols["I"][mv[arcs]] * scale[mv[arcs]], cols["J"][mv[arcs]] * scale[mv[arcs]],
                                    cols["K"][mv[arcs]] * scale[mv[arcs]], cols["R"][mv[arcs]] * scale[mv[arcs]])
    prog = GcodeProgram(
        line=(mv + 1).astype(np.int64), motion=mot.astype(np.int64), start_mm=start[:, :3].copy(),
        end_mm=end[:, :3].copy(), start_ab_deg=start[:, 3:].copy(), end_ab_deg=end[:, 3:].copy(), centre_mm=centre,
        plane=plane.astype(np.int64), feed_mm_min=np.full(k, np.nan), duration_s=np.full(k, np.nan),
        inverse_time=inverse[mv] & (mot > 0), exact_stop=stop_line[mv], blend_tol_mm=blend_line[mv],
        dwell_before_s=np.zeros(k), spindle_rpm=rpm_line[mv], uses_ab=bool(np.any(~np.isnan(cols["A"]))
                                                                            or np.any(~np.isnan(cols["B"]))),
        warnings=tuple(warn), source=source)
    # feeds and durations
    length = _move_lengths(prog)
    rot = np.linalg.norm(prog.end_ab_deg - prog.start_ab_deg, axis=1)
    f = feed_line[mv]
    g94 = (mot > 0) & ~prog.inverse_time
    g93 = prog.inverse_time
    prog.feed_mm_min[g94] = f[g94]
    prog.duration_s[g94] = np.where(length[g94] > 0, length[g94], rot[g94]) / f[g94] * S_PER_MIN
    dist93 = np.where(length[g93] > 0, length[g93], rot[g93])
    prog.feed_mm_min[g93] = f[g93] * dist93
    prog.duration_s[g93] = S_PER_MIN / f[g93]
    # dwells: before the move of their line, or of the next move
    if len(dwell_lines):
        secs = p_col[dwell_lines]
        at = np.searchsorted(mv, dwell_lines, side="left")
        inside = at < k
        np.add.at(prog.dwell_before_s, at[inside], secs[inside])
        object.__setattr__(prog, "dwell_end_s", float(secs[~inside].sum()))
    for msg in warn:
        warnings.warn(msg, GcodeWarning, stacklevel=2)
    return prog


_DELETE_SPACE = str.maketrans("", "", " \t\r\f\v")
_NUMBER_CHARS = np.zeros(256, dtype=bool)
_NUMBER_CHARS[np.frombuffer(b"0123456789.+-", dtype=np.uint8)] = True
_LETTER_CHARS = np.zeros(256, dtype=bool)
_LETTER_CHARS[ord("A"):ord("Z") + 1] = True
_ALL_LETTERS = bytes(range(ord("A"), ord("Z") + 1))


def _strip(text: str) -> tuple[str, int | None]:
    """The program's text upper-cased, without comments and blanks, cut at its end ``%`` (one line per
    line), and the 0-based line of the first words after that ``%`` (None: nothing there)."""
    up = text.upper()
    if "(" in up:
        up = _PAREN.sub("", up)
    if ";" in up:
        up = _SEMI.sub("", up)
    up = up.translate(_DELETE_SPACE)
    if "%" not in up:
        return up, None
    # % delimiters: the first non-empty line may be %, the next % line ends the program
    lines_txt = up.split("\n")
    pct = [i for i, t in enumerate(lines_txt) if t == "%"]
    if not pct:
        return up, None
    first = next((i for i, t in enumerate(lines_txt) if t), None)
    end_line = len(lines_txt)
    if first == pct[0]:
        lines_txt[pct[0]] = ""
        if len(pct) > 1:
            end_line = pct[1]
    else:
        end_line = pct[0]
    after = next((i for i in range(end_line + 1, len(lines_txt)) if lines_txt[i]), None)
    return "\n".join(lines_txt[:end_line]), after


def _tokenise(body: str, text: str, source: str) -> tuple[Any, FloatArray, IntArray, int, IntArray, IntArray]:
    """Letters (uint8), values, 0-based lines, the line count, and the byte spans (start, stop) of the
    words of ``body`` (stripped).

    The whole text at once: a byte table check for stray characters and letters without numbers, then
    :func:`scan_words` (the tokeniser of :func:`move_arrays` too) for the numbers, each of which must
    run to the next letter or line end; anything irregular goes to :func:`_locate_error`.
    """
    raw = body.encode("ascii", errors="replace")
    b = np.frombuffer(raw, dtype=np.uint8)
    is_letter = _LETTER_CHARS[b]
    is_num = _NUMBER_CHARS[b]
    is_nl = b == 10
    ok = bool(np.all(is_letter | is_num | is_nl))
    if ok and len(b):
        # every number run preceded by a letter
        starts = np.flatnonzero(is_num & ~np.r_[False, is_num[:-1]])
        ok = bool(np.all(starts > 0)) and bool(np.all(is_letter[np.maximum(starts - 1, 0)]))
    letter = np.zeros(0, np.uint8)
    if ok:
        letter, wline, value, wpos, wstop, good = scan_words(b, _ALL_LETTERS, every=True)
        # a number after every letter, all of its run ("X1.2.3", "X1-2" and a lone sign are not numbers):
        # the byte after it is no number character (a number lies inside its run)
        ok = bool(np.all(good)) and not bool(np.any(np.r_[is_num, False][wstop]))
    if not ok:
        _locate_error(body, text, source)
    if not len(letter):
        raise InputError(f"{source}: no G-code blocks in the program")
    n_lines = int(np.count_nonzero(is_nl)) + 1
    return letter, value, wline, n_lines, wpos, wstop


def _locate_error(body: str, text: str, source: str) -> None:
    """Raise the InputError of the first irregular token of ``body`` (the slow, exact tokeniser)."""
    groups = _TOKEN.findall(body)
    line = 0
    first_o = None
    all_lines = text.split("\n")
    for letter, value, nl, stray in groups:
        if nl:
            line += 1
            continue
        if letter:
            if letter == "O" and first_o is None:
                first_o = (line, value)
            continue
        if first_o is not None:  # an O-word line is refused as such
            raise InputError(f"{source}: line {first_o[0] + 1}: O{first_o[1]} (O-word subroutines and flow "
                             f"control) is not supported")
        raw = all_lines[line].strip() if line < len(all_lines) else ""
        why = {"#": "parameters (#)", "[": "expressions ([ ])", "]": "expressions ([ ])", "(": "an unclosed comment",
               ")": "an unmatched )", "/": "block delete (/)", "%": "% inside the program", "O": "O-words",
               "=": "parameter assignment", "+": "a sign without a number", "-": "a sign without a number",
               ".": "a stray decimal point"}.get(stray)
        if why is None and stray.isalpha():
            why = f"a {stray} word without a number"
        if why is None and stray.isdigit():
            why = "a number without a word letter"
        raise InputError(f"{source}: line {line + 1}: {why or repr(stray)} is not supported: {raw[:60]}")
    raise InputError(f"{source}: a malformed number in the program")  # pragma: no cover - the table check found one


def read_gcode(path: str | Path, lenient: bool = False) -> GcodeProgram:
    """Read a ``.ngc``/``.nc``/``.gcode`` program file (:func:`parse_gcode`)."""
    from ..fileio import read_text

    p = Path(path)
    if p.suffix.lower() not in PROGRAM_EXTENSIONS:
        raise InputError(f"{p}: a G-code program must end in {', '.join(PROGRAM_EXTENSIONS)}")
    return parse_gcode(read_text(p, "G-code program"), str(p), lenient=lenient)


def _num(v: float) -> str:
    return f"{v:g}"


def _ffill(here: IntArray, default: int) -> IntArray:
    """Carry the last value >= 0 forward (``default`` before the first)."""
    idx = np.maximum.accumulate(np.where(here >= 0, np.arange(len(here)), -1))
    return np.where(idx >= 0, here[np.maximum(idx, 0)], default)


def _ffill_float(here: FloatArray, default: float) -> FloatArray:
    """Carry the last value that is not NaN forward (``default`` before the first)."""
    pos = np.flatnonzero(here == here)
    if len(pos) <= len(here) // 4:  # few values (modal codes, F): each repeated up to the next one, the same values
        out = np.empty(len(here))
        first = int(pos[0]) if len(pos) else len(here)
        out[:first] = default
        if len(pos):
            out[first:] = np.repeat(here[pos], np.diff(np.append(pos, len(here))))
        return out
    idx = np.where(here == here, np.arange(len(here)), -1)
    np.maximum.accumulate(idx, out=idx)
    return np.where(idx >= 0, here[np.maximum(idx, 0)], default)


def _arc_centres(source: str, lines: IntArray, p0: FloatArray, p1: FloatArray, mot: IntArray, plane: IntArray,
                 i_mm: FloatArray, j_mm: FloatArray, k_mm: FloatArray, r_mm: FloatArray) -> FloatArray:
    """(a, 3) centres of arcs (the axis coordinate the start's), from I J K offsets or R."""
    out = np.empty((len(lines), 3))
    offs = np.column_stack([i_mm, j_mm, k_mm])
    for pl, (a1, a2, ax) in _PLANE_AXES.items():
        sel = np.flatnonzero(plane == pl)
        if not len(sel):
            continue
        has_r = ~np.isnan(r_mm[sel])
        o1, o2, o3 = offs[sel, a1], offs[sel, a2], offs[sel, ax]
        has_off = ~np.isnan(o1) | ~np.isnan(o2)
        wrong = ~np.isnan(o3)
        if wrong.any():
            q = int(np.flatnonzero(wrong)[0])
            raise InputError(f"{source}: line {int(lines[sel[q]])}: {_OFFSET_LETTER[ax]} is not an offset of an arc "
                             f"in the G{pl} plane (its offsets are {_OFFSET_LETTER[a1]} and {_OFFSET_LETTER[a2]})")
        both = has_r & has_off
        none = ~has_r & ~has_off
        for mask, why in ((both, "give R or the centre offsets, not both"),
                          (none, f"an arc needs R or {_OFFSET_LETTER[a1]}/{_OFFSET_LETTER[a2]} centre offsets")):
            if mask.any():
                raise InputError(f"{source}: line {int(lines[sel[np.flatnonzero(mask)[0]]])}: {why}")
        c = np.empty((len(sel), 3))
        c[:, ax] = p0[sel, ax]
        s1, s2 = p0[sel, a1], p0[sel, a2]
        e1, e2 = p1[sel, a1], p1[sel, a2]
        # offsets
        io = np.flatnonzero(~has_r)
        c1 = s1 + np.nan_to_num(o1)
        c2 = s2 + np.nan_to_num(o2)
        if len(io):
            r0 = np.hypot(s1[io] - c1[io], s2[io] - c2[io])
            r1 = np.hypot(e1[io] - c1[io], e2[io] - c2[io])
            bad = (np.abs(r1 - r0) > ARC_RADIUS_MM) & (np.abs(r1 - r0) > ARC_RADIUS_REL * r0)
            bad |= r0 <= TOL.length_mm
            if bad.any():
                q = int(io[np.flatnonzero(bad)[0]])
                raise InputError(f"{source}: line {int(lines[sel[q]])}: the arc's radius to its end "
                                 f"{r1[np.flatnonzero(bad)[0]]:.6g} mm differs from the radius to its start "
                                 f"{r0[np.flatnonzero(bad)[0]]:.6g} mm")
        ro = np.flatnonzero(has_r)
        if len(ro):
            r = r_mm[sel][ro]
            d1, d2 = e1[ro] - s1[ro], e2[ro] - s2[ro]
            chord = np.hypot(d1, d2)
            if np.any(chord <= TOL.length_mm):
                q = int(ro[np.flatnonzero(chord <= TOL.length_mm)[0]])
                raise InputError(f"{source}: line {int(lines[sel[q]])}: an R arc must end away from its start "
                                 f"(a full circle needs centre offsets)")
            half = 0.5 * chord
            ar = np.abs(r)
            over = half > ar * (1.0 + ARC_RADIUS_REL)
            if over.any():
                q = int(np.flatnonzero(over)[0])
                raise InputError(f"{source}: line {int(lines[sel[ro[q]]])}: radius R{r[q]:g} mm is too small for "
                                 f"the arc's chord {chord[q]:.6g} mm")
            h = np.sqrt(np.maximum(ar * ar - half * half, 0.0))
            # G2 with R > 0 (short clockwise) and G3 with R < 0 (long counter-clockwise): centre right of the chord
            right = (mot[sel][ro] == 2) == (r > 0)
            side = np.where(right, -1.0, 1.0)
            n1, n2 = -d2 / chord, d1 / chord  # the chord turned left
            c1[ro] = 0.5 * (s1[ro] + e1[ro]) + side * h * n1
            c2[ro] = 0.5 * (s2[ro] + e2[ro]) + side * h * n2
        c[:, a1], c[:, a2] = c1, c2
        out[sel] = c
    return out


def _arc_geometry(prog: GcodeProgram, idx: IntArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, Any]:
    """Start angle, signed sweep [rad], start and end radii [mm], and (a1, a2, ax) index columns of arcs ``idx``."""
    pl = prog.plane[idx]
    ax_idx = np.array([_PLANE_AXES[int(p)] for p in pl], dtype=np.intp).reshape(-1, 3)
    rows = np.arange(len(idx))
    s, e, c = prog.start_mm[idx], prog.end_mm[idx], prog.centre_mm[idx]
    a1, a2 = ax_idx[:, 0], ax_idx[:, 1]
    v0 = np.column_stack([s[rows, a1] - c[rows, a1], s[rows, a2] - c[rows, a2]])
    v1 = np.column_stack([e[rows, a1] - c[rows, a1], e[rows, a2] - c[rows, a2]])
    th0 = np.arctan2(v0[:, 1], v0[:, 0])
    th1 = np.arctan2(v1[:, 1], v1[:, 0])
    ccw = prog.motion[idx] == 3
    sweep = np.where(ccw, np.mod(th1 - th0, 2 * np.pi), -np.mod(th0 - th1, 2 * np.pi))
    full = np.abs(sweep) <= TOL.angle_rad  # start == end: a full circle
    sweep = np.where(full, np.where(ccw, 2 * np.pi, -2 * np.pi), sweep)
    return th0, sweep, np.hypot(v0[:, 0], v0[:, 1]), np.hypot(v1[:, 0], v1[:, 1]), ax_idx


def polyline_point_count(prog: GcodeProgram, chord_tol_mm: float) -> float:
    """About how many points :meth:`GcodeProgram.polyline` makes at ``chord_tol_mm`` [mm], in float
    (an infinite count is ``inf``, nothing is cast): one per move and the start, and per arc its sweep
    over the angle step whose chord error ``r (1 - cos(step / 2))`` is the tolerance (within one point
    per move of the points made: those round each arc's pieces up)."""
    arcs = np.flatnonzero(prog.motion >= 2)
    if not len(arcs):
        return float(prog.n_moves + 1)
    _, sweep, r0, r1, _ = _arc_geometry(prog, arcs)
    r = np.maximum(r0, r1)
    step = 2.0 * np.arccos(np.clip(1.0 - chord_tol_mm / np.maximum(r, TINY), -1.0, 1.0))
    return float(np.sum(np.abs(sweep) / np.maximum(step, TOL.angle_rad))) + prog.n_moves + 1


def check_polyline_points(prog: GcodeProgram, chord_tol_mm: float, max_points: int) -> None:
    """Refuse (:class:`~finplan.errors.PathError`) a chord tolerance [mm] that would divide the program's
    arcs into more than ``max_points`` points (:func:`polyline_point_count`), before any point is made."""
    from ..errors import PathError
    from ..toolpaths.model import count_text

    arcs = np.flatnonzero(prog.motion >= 2)
    if not len(arcs):
        return
    n_points = polyline_point_count(prog, chord_tol_mm)
    if not n_points <= max_points:
        _, _, r0, r1, _ = _arc_geometry(prog, arcs)
        r = np.maximum(r0, r1)
        raise PathError(f"{prog.source}: path.chord_tol_mm {chord_tol_mm:g} mm divides the program's {len(arcs):,} "
                        f"arcs (radius up to {float(np.max(r)):.4g} mm) into about {count_text(n_points)} points, "
                        f"more than the {max_points:,} a path may have; raise path.chord_tol_mm")


def _move_lengths(prog: GcodeProgram) -> FloatArray:
    d = prog.end_mm - prog.start_mm
    length = np.sqrt(np.einsum("ij,ij->i", d, d))
    arcs = np.flatnonzero(prog.motion >= 2)
    if len(arcs):
        _, sweep, r0, r1, ax_idx = _arc_geometry(prog, arcs)
        rows = np.arange(len(arcs))
        dz = d[arcs][rows, ax_idx[:, 2]]
        # the radius at the start, as rs274 measures an arc (start and end radii may differ by the tolerance)
        length[arcs] = np.hypot(np.abs(sweep) * r0, dz)
    return length


def _polyline(prog: GcodeProgram, chord_tol_mm: float) -> ProgramPolyline:
    k = prog.n_moves
    pieces = np.ones(k, dtype=np.int64)
    arcs = np.flatnonzero(prog.motion >= 2)
    if len(arcs):
        th0, sweep, r0, r1, ax_idx = _arc_geometry(prog, arcs)
        r = np.maximum(r0, r1)
        step = 2.0 * np.arccos(np.clip(1.0 - chord_tol_mm / np.maximum(r, TINY), -1.0, 1.0))
        pieces[arcs] = np.maximum(np.ceil(np.abs(sweep) / np.maximum(step, TOL.angle_rad) - TOL.round_slack), 1)
        pieces[arcs] = np.maximum(pieces[arcs], np.ceil(np.abs(sweep) / (np.pi / 2)).astype(np.int64))
    n = int(pieces.sum()) + 1
    move = np.empty(n, dtype=np.int64)
    move[0] = -1
    move[1:] = np.repeat(np.arange(k), pieces)
    first = np.r_[0, np.cumsum(pieces)[:-1]]
    frac = (np.arange(1, n) - 1 - first[move[1:]] + 1) / pieces[move[1:]]
    m = move[1:]
    s, e = prog.start_mm[m], prog.end_mm[m]
    pts = np.empty((n, 3))
    pts[0] = prog.start_mm[0] if k else 0.0
    pts[1:] = s + frac[:, None] * (e - s)
    ab = np.empty((n, 2))
    ab[0] = prog.start_ab_deg[0] if k else 0.0
    ab[1:] = prog.start_ab_deg[m] + frac[:, None] * (prog.end_ab_deg[m] - prog.start_ab_deg[m])
    if len(arcs):
        where = np.flatnonzero(prog.motion[m] >= 2)  # samples on arcs
        arc_of = np.searchsorted(arcs, m[where])
        f = frac[where]
        th = th0[arc_of] + f * sweep[arc_of]
        rr = r0[arc_of] + f * (r1[arc_of] - r0[arc_of])
        c = prog.centre_mm[m[where]]
        cols = ax_idx[arc_of]
        rows = where + 1
        pts[rows, cols[:, 0]] = c[np.arange(len(where)), cols[:, 0]] + rr * np.cos(th)
        pts[rows, cols[:, 1]] = c[np.arange(len(where)), cols[:, 1]] + rr * np.sin(th)
        # the arc's own end point exactly
        ends = where[f >= 1.0]
        pts[ends + 1] = prog.end_mm[m[ends]]
    return ProgramPolyline(pts, ab, move, np.r_[1.0, frac])


# --- the one tokeniser: words found by array operations on the bytes (both readers) -------------------

#: a number read by the exact fast path, m / 10**k with at most 15 digits (m < 2**53, k <= 15): one
#: correctly rounded division of exact floats, the float Python's float() reads from the same text
_FAST_DIGITS = 15
#: bytes after a letter looked at by the fast path (sign, 15 digits, the dot, the byte that ends it)
_WINDOW = _FAST_DIGITS + 3
_NUMBER = re.compile(rb"[+-]?(?:\d+\.?\d*|\.\d+)")
#: bytes of program text scanned per chunk (whole lines; the temporaries stay in the cache)
_CHUNK_BYTES = 1 << 18

try:  # the optional compiled reader of the numbers (setup.py builds it where a C compiler is found)
    from .._fastfmt import scan_numbers as _scan_numbers
except ImportError:  # pragma: no cover - installed without a C compiler: the array operations below
    _scan_numbers = None


def _scan_chunk(b: np.ndarray, letters: bytes) -> tuple[IntArray, FloatArray, IntArray, BoolArray]:
    """Every letter of ``letters`` in the uint8 ASCII text ``b``: its byte position, the value of the
    number after it, the byte after that number, and whether a number follows it at all.

    The number is the longest ``[+-]?(\\d+\\.?\\d*|\\.\\d+)`` after the letter, read by the compiled
    reader (``finplan._fastfmt.scan_numbers``) where it was built, else found by array operations on
    the bytes after each letter (the reference: the same values bit for bit, as ``m / 10**k`` from the
    same digits); one of more than :data:`_FAST_DIGITS` digits is read by Python's ``float``.
    """
    lut = np.zeros(256, bool)
    lut[np.frombuffer(letters, np.uint8)] = True
    pos = np.flatnonzero(lut[b])
    if _scan_numbers is not None:  # the compiled reader of the same numbers (same values, bit for bit)
        value = np.empty(len(pos))
        stop = np.empty(len(pos), np.int64)
        ok = np.empty(len(pos), bool)
        slow_mark = np.empty(len(pos), np.uint8)
        _scan_numbers(np.ascontiguousarray(b), pos.astype(np.int64, copy=False), value, stop, ok.view(np.uint8),
                      slow_mark)
        slow = np.flatnonzero(slow_mark)
        if len(slow):
            raw = b.tobytes()
            for i in slow.tolist():
                hit = _NUMBER.match(raw, int(pos[i]) + 1)
                value[i] = float(hit.group()) if hit else math.nan
        return pos, value, stop, ok
    pad = np.concatenate([b, np.zeros(_WINDOW + 1, np.uint8)])
    sign = (pad[pos + 1] == 43) | (pad[pos + 1] == 45)
    start = pos + 1 + sign
    cols = np.arange(_WINDOW)
    # (n, WINDOW) the bytes from the number's first digit or dot (rows of a strided view: no index matrix)
    w = np.lib.stride_tricks.sliding_window_view(pad, _WINDOW)[start]
    digit = (w >= 48) & (w <= 57)
    d1 = np.argmin(np.append(digit, np.zeros((len(w), 1), bool), axis=1), axis=1)  # integer digits
    rows = np.arange(len(w))
    has_dot = w[rows, np.minimum(d1, _WINDOW - 1)] == 46
    after = ~digit & (cols > d1[:, None])
    first = np.where(after.any(axis=1), np.argmax(after, axis=1), _WINDOW)
    d2 = np.where(has_dot, first - d1 - 1, 0)  # fraction digits
    ok = (d1 > 0) | (d2 > 0)
    total = d1 + d2
    fast = ok & (total <= _FAST_DIGITS) & (d1 < _WINDOW) & (first < _WINDOW)
    end = d1 + has_dot + d2  # bytes of the number after its sign
    m = np.zeros(len(w), np.int64)
    top = int(end[fast].max()) if fast.any() else 0
    for k in range(top):
        c = w[:, k]
        take = fast & (k < end) & (c != 46)
        m = np.where(take, m * 10 + (c.astype(np.int64) - 48), m)
    value = m.astype(np.float64) / 10.0 ** np.where(fast, d2, 0)
    value = np.where(pad[pos + 1] == 45, -value, value)
    stop = start + end
    slow = np.flatnonzero(ok & ~fast | ~ok & (d1 >= _WINDOW))
    if len(slow):
        raw = b.tobytes()
        for i in slow.tolist():
            hit = _NUMBER.match(raw, int(pos[i]) + 1)
            ok[i] = hit is not None
            value[i] = float(hit.group()) if hit else math.nan
            stop[i] = hit.end() if hit else pos[i] + 1
    return pos, value, stop, ok


def scan_words(b: np.ndarray, letters: bytes,
               every: bool = False) -> tuple[Any, IntArray, FloatArray, IntArray, IntArray, BoolArray]:
    """The words of ``letters`` in the uint8 ASCII program text ``b`` (upper case, comments removed).

    Returns, per word in text order: the letter (uint8), its 0-based line, the value of the number
    after it, its byte position, the byte after its number, and whether a number follows it.  By
    default only the letters a number follows are returned (the byte positions then empty); with
    ``every`` every occurrence of a letter, with its positions (where no number follows, the value
    is meaningless).  Scanned in chunks of whole lines.  The tokeniser of both :func:`parse_gcode`
    and :func:`move_arrays`.
    """
    newlines = np.flatnonzero(b == 10)
    # chunk ends just after a line end at or beyond every _CHUNK_BYTES (the text's end last)
    ends = newlines[np.unique(np.searchsorted(newlines, np.arange(_CHUNK_BYTES, len(b), _CHUNK_BYTES)))
                    .clip(max=len(newlines) - 1)] + 1 if len(newlines) else np.zeros(0, np.int64)
    bounds = np.unique(np.concatenate([[0], ends, [len(b)]])).astype(np.int64).tolist()
    cols: list[tuple[Any, ...]] = []
    for at, stop_at in zip(bounds[:-1], bounds[1:]):
        pos, value, stop, ok = _scan_chunk(b[at:stop_at], letters)
        if not every:
            keep = np.flatnonzero(ok)
            pos, value, ok = pos[keep], value[keep], ok[keep]
        lo, hi = np.searchsorted(newlines, [at, stop_at]).tolist()
        line = np.searchsorted(newlines[lo:hi] - at, pos) + lo
        cols.append((b[at:stop_at][pos], line, value, pos + at if every else pos[:0],
                     stop + at if every else pos[:0], ok))
    if not cols:
        return (np.zeros(0, np.uint8), np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64),
                np.zeros(0, np.int64), np.zeros(0, bool))
    if len(cols) == 1:
        return cols[0]  # type: ignore[return-value]
    return tuple(np.concatenate(x) for x in zip(*cols))  # type: ignore[return-value]


def _last_per_line(line_of: IntArray, values: Any, n_lines: int, fill: float) -> FloatArray:
    """(n_lines,) the last of ``values`` given on each line (``line_of`` non-decreasing), ``fill`` elsewhere."""
    out = np.full(n_lines, fill, dtype=values.dtype if values.dtype.kind == "f" else float)
    if len(line_of):
        last = np.append(line_of[1:] != line_of[:-1], True)
        out[line_of[last]] = values[last]
    return out


def _carry_axis(v: FloatArray, absolute: BoolArray, start: float) -> FloatArray:
    """An axis's position after each row: ``v`` (NaN where the row has no word for it) sets it where
    ``absolute`` and adds to it elsewhere, one row after the other from ``start`` (NaN: unset, where
    an incremental word sets it as from 0), summed in the rows' order as a controller does."""
    if absolute.all():
        return _ffill_float(v, start)
    given = v == v
    pos = _ffill_float(np.where(given & absolute, v, np.nan), start)  # the last absolute set
    rel = given & ~absolute
    if not rel.any():
        return pos
    # runs of incremental words: each summed in order from the value before it (an exact running sum)
    idx = np.flatnonzero(given)
    r = rel[idx]
    run_start = idx[r & ~np.r_[False, r[:-1]]]
    out = pos.copy()
    at = np.flatnonzero(rel)
    run_of = np.searchsorted(run_start, at, side="right") - 1
    bounds = np.searchsorted(at, run_start)
    ends = np.r_[bounds[1:], len(at)]
    if len(run_start) * 8 < len(at):  # few runs: one cumulative sum each
        for s, e, r0 in zip(bounds.tolist(), ends.tolist(), run_start.tolist()):
            before = out[r0 - 1] if r0 > 0 else start
            vals = v[at[s:e]]
            out[at[s:e]] = np.cumsum(vals) if before != before else np.cumsum(np.r_[before, vals])[1:]
    else:  # many short runs: one Python pass
        vals = v[at].tolist()
        res = [0.0] * len(at)
        prev_run = -1
        acc = 0.0
        rs = run_start.tolist()
        for q, (ru, x) in enumerate(zip(run_of.tolist(), vals)):
            if ru != prev_run:
                r0 = rs[ru]
                before = float(out[r0 - 1]) if r0 > 0 else start
                acc = x if before != before else before + x
                prev_run = ru
            else:
                acc = acc + x
            res[q] = acc
        out[at] = res
    # carry each run's last value down to the next given row
    hold = np.where(given, np.arange(len(v)), -1)
    np.maximum.accumulate(hold, out=hold)
    return np.where(hold >= 0, out[np.maximum(hold, 0)], start)


# --- the limits gate's view: every move's commanded position and feed, never refusing -----------------

class ProgramMoves(NamedTuple):
    """The moves of a G-code text as whole arrays (one row per G0/G1/G2/G3 block with an axis word).

    line : (n,) int64, the block's program line (1-based).
    motion : (n,) int64, the modal motion mode (0, 1, 2, 3).
    xyz_mm : (n, 3) float, the commanded position after the block [mm] (NaN for an axis never set).
    feed_mm_s : (n,) float, the feed [mm/s] (NaN for rapids and before any F).
    relative : (n,) bool, the block was under G91.
    fed : (n,) bool, the block has a feed (``feed_mm_s`` is not None in
        :func:`finplan.program.gcode.program_moves`; under G93 a block from an axis never set has
        the feed NaN).
    """

    line: IntArray
    motion: IntArray
    xyz_mm: FloatArray
    feed_mm_s: FloatArray
    relative: BoolArray
    fed: BoolArray


_MOVE_COMMENT = re.compile(r"\([^()\n]*\)")
_MOVE_SEMICOLON = re.compile(r";[^\n]*")


def _ascii_words(s: str) -> str:
    """``s`` (upper-cased) with every non-ASCII decimal digit as its ASCII digit (``float`` and ``\\d``
    read them so) and every other non-ASCII character as ``?`` (it ends a word, as it does for the
    regular expression ``[A-Z][+-]?(\\d+\\.?\\d*|\\.\\d+)``)."""
    import unicodedata

    table = {}
    for ch in set(s):
        if ord(ch) > 127:
            table[ord(ch)] = str(unicodedata.decimal(ch)) if ch.isdecimal() else "?"
    return s.translate(table)


#: the G codes of the modal groups move_arrays reads: motion, units, distance mode, feed mode
_MODAL_GROUPS = ((0.0, 1.0, 2.0, 3.0), (20.0, 21.0), (90.0, 91.0), (93.0, 94.0))


def _line_words(text: str) -> tuple[int, list[FloatArray], FloatArray, list[FloatArray]]:
    """The words :func:`move_arrays` reads, per line: ``(n_lines, [x, y, z], f, [motion, units, distance,
    feed_mode])``, each (n_lines,) the last word of its letter (or the last G code of its modal group) on
    the line, NaN where it has none.  The reference (array operations on :func:`scan_words`' words)."""
    lines = text.splitlines()
    n_lines = len(lines)
    s = "\n".join(lines)
    if "(" in s:
        s = _MOVE_COMMENT.sub("", s)
    if ";" in s:
        s = _MOVE_SEMICOLON.sub("", s)
    s = s.upper().replace(" ", "")
    if not s.isascii():
        s = _ascii_words(s)
    letter, line_of, value, _, _, _ = scan_words(np.frombuffer(s.encode("ascii"), np.uint8), b"GXYZF")

    def of(ch: str) -> tuple[IntArray, FloatArray]:
        pick = letter == ord(ch)
        return line_of[pick], value[pick]

    g_line, g_val = of("G")
    uniq, inv = np.unique(g_val, return_inverse=True)
    g = np.array([round(v, 1) for v in uniq.tolist()], dtype=float)[inv.reshape(-1)] if len(uniq) else g_val
    groups = []
    for codes in _MODAL_GROUPS:
        pick = np.isin(g, codes)
        groups.append(_last_per_line(g_line[pick], g[pick], n_lines, np.nan))
    axes = [_last_per_line(*of(ch), n_lines, np.nan) for ch in "XYZ"]
    return n_lines, axes, _last_per_line(*of("F"), n_lines, np.nan), groups


try:  # the optional compiled reader of the same words (setup.py builds it where a C compiler is found)
    from .._fastfmt import count_lines as _count_lines
    from .._fastfmt import move_words as _move_words
except ImportError:  # pragma: no cover - installed without a C compiler
    _move_words = None


def _line_words_compiled(text: str) -> "tuple[int, list[FloatArray], FloatArray, list[FloatArray]] | None":
    """:func:`_line_words` by one compiled pass over the text (``finplan._fastfmt.move_words``: the same
    values bit for bit), or None where it declines (not built, a character over 127, a number of more
    than 15 digits, a G value within 0.05 of a modal code but not equal to it)."""
    if _move_words is None or not text.isascii():
        return None
    raw = text.encode("ascii")
    n = _count_lines(raw)
    out = np.empty((8, n))
    if _move_words(raw, np.empty(len(raw), np.uint8), *out) != 0:
        return None
    return n, [out[0], out[1], out[2]], out[3], [out[4], out[5], out[6], out[7]]


def move_arrays(text: str) -> ProgramMoves:
    """Every move of a G-code text with the modal state a controller carries to it, as whole arrays.

    The reading of :func:`finplan.limits.check_program`: it never refuses (anything it does not know is
    passed over), it reads only G (motion 0-3, G90/G91, G20/G21, G93/G94), X Y Z and F, line by line
    as ``splitlines`` cuts the text, comments ``( ... )`` and ``;`` removed, spaces ignored; an axis
    never set is NaN (an incremental word sets it as from 0); F is the last one given anywhere
    (mm/min, in the block's units, under G94; under G93 blocks per minute: the feed is the block's
    XYZ length times F).  The tokeniser (:func:`scan_words`) and the modal carry (forward fills, the
    running sums of incremental words) are those of :func:`parse_gcode`; there is no loop per line.
    """
    words = _line_words_compiled(text)
    if words is None:
        words = _line_words(text)
    n_lines, axes, f_last, groups = words
    motion, inch, absolute, inverse = (
        _ffill_float(last, default) if np.any(last == last) else np.full(n_lines, default)
        for last, default in zip(groups, (-1.0, 21.0, 90.0, 94.0)))
    inch, absolute, inverse = inch == 20, absolute == 90, inverse == 93
    feed = _ffill_float(f_last, np.nan)
    has_axis = np.zeros(n_lines, bool)
    for a in axes:
        has_axis |= a == a
    move = np.flatnonzero(has_axis & (motion >= 0))
    scale = np.where(inch[move], MM_PER_INCH, 1.0)
    rel = ~absolute[move]
    xyz = np.column_stack([_carry_axis(a[move] * scale, ~rel, np.nan) for a in axes]) if len(move) \
        else np.zeros((0, 3))
    mot = motion[move].astype(np.int64)
    f_move = feed[move]
    feed_mm_s = np.where(mot != 0, f_move * scale / S_PER_MIN, np.nan)
    fed = (mot != 0) & (f_move == f_move)
    g93 = np.flatnonzero(fed & inverse[move])
    if len(g93):  # the block's length (from the origin for axes unset before it) times F
        before = np.vstack([np.full((1, 3), np.nan), xyz[:-1]])[g93]
        dist = np.array(list(map(math.dist, np.where(before == before, before, 0.0).tolist(), xyz[g93].tolist())))
        feed_mm_s[g93] = dist * f_move[g93] / S_PER_MIN
    return ProgramMoves(move.astype(np.int64) + 1, mot, xyz.reshape(-1, 3), feed_mm_s, rel, fed)
