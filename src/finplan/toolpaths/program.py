"""The ``program`` pattern: a G-code program (``path.file``) read back as the path.

The path is the program's feed motion (G1, G2, G3; arcs divided within
``path.chord_tol_mm``): the rapids before the first feed move and after the
last are the approach and the retreat, and so are a pure tool-axis (Z) feed
move right after the approach (the plunge) and right before the retreat (a
feed retract); rapids between feed moves stay in the path as straight moves
(``meta["rapid_moves"]``).  A program finplan wrote reads back as the points
of its trajectory, within the program's decimals.

Orientation: with a surface, the points are projected onto it along
``path.region.direction`` and take its outward normals there (the largest
correction is ``meta["surface_gap_mm"]``, a warning when it is above
``path.chord_tol_mm``; the recipe's lead and tilt apply on top); without one, the spindle direction of the A and B
axes (finplan's head convention ``spindle = Rx(A) Ry(B) (0, 0, 1)``,
:mod:`finplan.program.gcode`) when the program moves them, taken as the tool
axis itself (the recipe's lead and tilt are in it already, and a re-plan
applies them again), else vertical (+z).

Timing (:func:`program_trajectory`): by the program's own F words.  A
program fed in G94 (finplan's three-axis programs) has each move's F as its
cruise and the controller's ramps, here the recipe's acceleration, jerk,
profile and corners (the program's F replace ``motion.feed_mm_s``).  With
G93 moves, dwells, inner rapids or turns of A/B in place, each move runs at its own feed (G94) or in its 1/F minutes (G93:
finplan's five-axis programs, whose F words carry the plan's ramps), dwells
(G4) and turns of A/B in place held at their point, inner rapids at
``motion.feed_mm_s`` (a program gives no rapid rate).  With ``motion.replan:
true`` the path is planned like any other, at the recipe's feed and limits
(:func:`finplan.trajectory.build.build_trajectory`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .._types import FloatArray
from ..errors import PathError
from ..tolerances import TINY, TOL
from ..units import S_PER_MIN
from .model import (CORNER_RAD, MAX_POINTS, Toolpath, _chord_angles, arc_length, count_text, default_spacing_mm,
                    row_norm)

if TYPE_CHECKING:  # pragma: no cover
    from ..geometry.base import Surface
    from ..program.gcode_read import GcodeProgram
    from ..recipe import PathSpec, Recipe, ToolSpec
    from ..trajectory.model import Trajectory

__all__ = ["generate", "program_section", "program_trajectory", "ab_normals"]


def ab_normals(ab_deg: FloatArray) -> FloatArray:
    """(n, 3) spindle directions (the outward normals) of A, B [deg]: ``Rx(A) Ry(B) (0, 0, 1)``."""
    a, b = np.radians(ab_deg[:, 0]), np.radians(ab_deg[:, 1])
    return np.column_stack([np.sin(b), -np.sin(a) * np.cos(b), np.cos(a) * np.cos(b)])


def program_section(prog: "GcodeProgram") -> tuple[int, int]:
    """The first and last move (inclusive) of the path: the feed motion without approach and retreat."""
    feed = np.flatnonzero(prog.motion > 0)
    if not len(feed):
        raise PathError(f"{prog.source}: the program has no feed moves (G1, G2, G3): no path")
    k0, k1 = int(feed[0]), int(feed[-1])

    def vertical(k: int) -> bool:
        d = prog.end_mm[k] - prog.start_mm[k]
        return (prog.motion[k] == 1 and float(np.hypot(d[0], d[1])) <= TOL.length_mm
                and not np.any(prog.end_ab_deg[k] != prog.start_ab_deg[k]))

    if k1 > k0 and vertical(k0) and (k0 == 0 or prog.motion[k0 - 1] == 0):
        k0 += 1
    if k1 > k0 and vertical(k1) and (k1 == prog.n_moves - 1 or prog.motion[k1 + 1] == 0):
        k1 -= 1
    return k0, k1


def generate(surface: "Surface | None", path: "PathSpec", tool: "ToolSpec") -> Toolpath:
    """The toolpath of the program ``path.file`` (see the module docstring)."""
    from ..program.gcode_read import read_gcode

    if path.file is None:
        raise PathError("path.file: the program pattern needs a G-code program file, none given")
    prog = read_gcode(path.file, lenient=bool(path.lenient))
    return program_toolpath(prog, surface, path)


def program_toolpath(prog: "GcodeProgram", surface: "Surface | None", path: "PathSpec") -> Toolpath:
    """The toolpath of an interpreted program (:func:`generate` without the file)."""
    k0, k1 = program_section(prog)
    poly = prog.polyline(path.chord_tol_mm, max_points=MAX_POINTS)  # too many arc points: refused before any
    # the points of moves k0..k1, with the start point of k0
    idx = np.flatnonzero((poly.move >= k0) & (poly.move <= k1))
    first = int(idx[0]) - 1
    sel = np.r_[first, idx]
    pts = np.array(poly.points_mm[sel], float)
    ab = np.array(poly.ab_deg[sel], float)
    move = poly.move[sel].copy()
    move[0] = k0 - 1
    # repeated points (a zero-length move, a rotary-only move): one point, unless a dwell holds there
    chord = np.diff(pts, axis=0)
    ln = row_norm(chord)
    keep = np.r_[True, ln > TOL.length_mm]
    # a move that goes nowhere in XYZ (a turn of A/B in place) is held at its point: its time is kept
    held_at = np.cumsum(keep)[~keep] - 1
    held_move = move[~keep]
    pts, ab, move = pts[keep], ab[keep], move[keep]
    if len(pts) < 2:
        raise PathError(f"{prog.source}: the program's feed moves give fewer than two distinct points")
    # pieces longer than the point spacing are divided, as every pattern's are (the program's points kept)
    spacing = path.max_spacing_mm if path.max_spacing_mm is not None else default_spacing_mm(path)
    piece = row_norm(np.diff(pts, axis=0))
    split_f = np.maximum(1.0, np.ceil(piece / spacing - TOL.round_slack))  # counted in float, checked, then cast
    if not float(np.sum(split_f)) + 1.0 <= MAX_POINTS:
        raise PathError(f"{prog.source}: the program's {float(np.sum(piece)):.4g} mm of feed moves at a point spacing "
                        f"of {spacing:g} mm (path.max_spacing_mm) need about {count_text(float(np.sum(split_f)) + 1)} "
                        f"points, more than the {MAX_POINTS:,} a path may have; raise path.max_spacing_mm")
    split = split_f.astype(np.int64)
    if np.any(split > 1):
        at = np.repeat(np.arange(len(piece)), split)
        first = np.r_[0, np.cumsum(split)[:-1]]
        frac = (np.arange(int(split.sum())) - first[at] + 1) / split[at]
        pts = np.vstack([pts[:1], pts[at] + frac[:, None] * (pts[at + 1] - pts[at])])
        ab = np.vstack([ab[:1], ab[at] + frac[:, None] * (ab[at + 1] - ab[at])])
        new_of_old = np.r_[0, np.cumsum(split)]  # where each old point went
        held_at = new_of_old[held_at]
        move = np.r_[move[:1], move[1:][at]]
    s = arc_length(pts)
    # breaks: corners between moves, stops (G61/G61.1), dwells and the ends of inner rapids
    ends = np.flatnonzero(np.r_[move[1:] != move[:-1], True])  # the last point of each move present
    inner = ends[(ends > 0) & (ends < len(pts) - 1)]
    d = np.diff(pts, axis=0)
    ang = np.zeros(len(pts))
    if len(pts) > 2:
        ang[1:-1] = _chord_angles(d, row_norm(d))
    brk_mask = np.zeros(len(pts), dtype=bool)
    brk_mask[[0, -1]] = True
    mv_at = move[inner]
    brk_mask[inner] = ang[inner] > CORNER_RAD
    brk_mask[inner] |= prog.exact_stop[mv_at]
    nxt = np.minimum(mv_at + 1, prog.n_moves - 1)
    brk_mask[inner] |= prog.dwell_before_s[nxt] > 0
    brk_mask[inner] |= (prog.motion[mv_at] == 0) | (prog.motion[nxt] == 0)
    f_at, f_nxt = prog.feed_mm_min[mv_at], prog.feed_mm_min[nxt]
    brk_mask[inner] |= (f_at != f_nxt) & ~(np.isnan(f_at) & np.isnan(f_nxt))  # one feed per move
    breaks = np.flatnonzero(brk_mask).astype(np.int64)
    corner = ang[breaks[1:-1]] if len(breaks) > 2 else np.zeros(0)
    projected = surface is not None
    gap = None
    chart = None
    if projected:
        from .region import PlaneChart

        chart = PlaneChart(surface, path.region.direction, box=((-1.0, -1.0), (1.0, 1.0)), normal=path.normal)
        smp = chart.sample(np.column_stack([pts @ chart.e1, pts @ chart.e2]))
        nrm = np.asarray(smp.normals, float)
        on = np.asarray(smp.points_mm, float)
        gap = float(np.max(row_norm(on - pts)))
        if gap > path.chord_tol_mm:
            import warnings

            from ..errors import FinplanWarning

            warnings.warn(f"{prog.source}: the program's points lie up to {gap:.4g} mm off the surface (more than "
                          f"path.chord_tol_mm {path.chord_tol_mm:g}): the path follows their projections",
                          FinplanWarning, stacklevel=2)
        pts = on
        s = arc_length(pts)
        orient = "surface"
    elif prog.uses_ab:
        nrm = ab_normals(ab)
        orient = "ab"
    else:
        nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
        orient = "vertical"

    def locate(s_query: FloatArray) -> tuple[FloatArray, FloatArray]:
        q = np.asarray(s_query, float)
        p = np.column_stack([np.interp(q, s, pts[:, i]) for i in range(3)])
        if chart is not None:  # on the surface again, with its normals
            on_s = chart.sample(np.column_stack([p @ chart.e1, p @ chart.e2]))
            return np.asarray(on_s.points_mm, float), np.asarray(on_s.normals, float)
        n = np.column_stack([np.interp(q, s, nrm[:, i]) for i in range(3)])
        return p, n / np.maximum(row_norm(n), TINY)[:, None]

    k_mv = np.arange(k0, k1 + 1)
    meta: dict[str, Any] = {
        "program": prog.source, "program_moves": int(k1 - k0 + 1), "program_lines": [int(prog.line[k0]),
                                                                                    int(prog.line[k1])],
        "rapid_moves": int(np.sum(prog.motion[k_mv] == 0)), "orientation": orient, "projected": projected,
        "chord_tol_mm": path.chord_tol_mm, "max_spacing_mm": spacing, "inverse_time": bool(np.any(prog.inverse_time[k_mv])),
        "warnings": list(prog.warnings)}
    rpm = prog.spindle_rpm[k_mv]
    if np.any(rpm > 0):
        meta["spindle_rpm"] = float(np.max(rpm))
    if gap is not None:
        meta["surface_gap_mm"] = gap
    tp = Toolpath(pts, nrm, s, breaks, corner, "program", locate, None, meta)
    # what the F-word timing needs, beside the toolpath (not in its meta, which files carry)
    object.__setattr__(tp, "_program", _ProgramLink(prog, move, (k0, k1), (held_at, held_move)))
    return tp


@dataclass(frozen=True)
class _ProgramLink:
    """A program toolpath's program: the interpreted moves, the move of each point (n,), the first and
    last move of the path, and the points (and moves) where XYZ-less moves are held."""

    prog: "GcodeProgram"
    move: Any
    section: tuple[int, int]
    held: tuple[Any, Any]


def _move_lengths_of(prog: "GcodeProgram") -> FloatArray:
    return prog.length_mm


def program_trajectory(toolpath: Toolpath, recipe: "Recipe") -> "Trajectory":
    """The trajectory of a program toolpath: re-planned (``motion.replan``) or timed by its F words."""
    from ..trajectory.build import build_trajectory, motion_for, tool_meta
    from ..trajectory.model import Trajectory, require_finite
    from ..trajectory.spin import spin_frames

    motion = motion_for(recipe)
    if recipe.motion.replan:
        tr = build_trajectory(toolpath, recipe.tool, motion, recipe.path)
        tr.meta["timing"] = "replanned"
        return tr
    link: _ProgramLink | None = getattr(toolpath, "_program", None)
    if link is None:
        raise PathError(f"the {toolpath.pattern} toolpath is not a program's: time it with build_trajectory")
    prog = link.prog
    k0, k1 = link.section
    ks = np.arange(k0, k1 + 1)
    fed = ks[prog.motion[ks] > 0]
    feeds = np.unique(prog.feed_mm_min[fed])
    held_at, _ = link.held
    if (not np.any(prog.inverse_time[fed]) and not np.any(prog.motion[ks] == 0)
            and not np.any(prog.dwell_before_s[ks[1:]] > 0) and not len(held_at)):
        # G94 feeds: each move's F is its cruise and the controller ramps, here at the recipe's limits
        import dataclasses

        first_piece_move = link.move[np.minimum(toolpath.breaks[:-1] + 1, toolpath.n - 1)]
        caps = prog.feed_mm_min[first_piece_move] / S_PER_MIN
        top = float(np.max(feeds)) / S_PER_MIN
        tr = build_trajectory(toolpath, recipe.tool, dataclasses.replace(motion, feed_mm_s=top), recipe.path,
                              move_caps_mm_s=caps)
        tr.meta.update({"timing": "program", "programmed_feed_mm_s": top})
        return tr
    move = link.move
    pts = toolpath.points_mm
    n = len(pts)
    # each piece (point i-1 -> i) takes its move's time in proportion to its share of the move
    piece_len = row_norm(np.diff(pts, axis=0))
    m = move[1:]
    total = np.zeros(prog.n_moves)
    np.add.at(total, m, piece_len)
    dur = np.array(prog.duration_s, float)
    g94 = (prog.motion > 0) & ~prog.inverse_time & (total > 0)  # at F along the path as it lies (projected)
    dur[g94] = total[g94] / prog.feed_mm_min[g94] * S_PER_MIN
    rapid = prog.motion == 0
    dur[rapid] = _move_lengths_of(prog)[rapid] / float(recipe.motion.feed_mm_s)
    share = np.where(total[m] > 0, piece_len / np.maximum(total[m], TINY), 1.0)
    dt = dur[m] * share
    # dwells: held at the point where the move after them starts; the last one at the end
    starts = np.flatnonzero(np.r_[True, m[1:] != m[:-1]])  # piece index (= its start point) of each move
    hold = np.zeros(n)
    hold[starts] = prog.dwell_before_s[m[starts]]
    hold[-1] = prog.dwell_before_s[k1 + 1] if k1 + 1 < prog.n_moves else prog.dwell_end_s
    held_at, held_move = link.held
    np.add.at(hold, held_at, dur[held_move] + prog.dwell_before_s[held_move])
    speed = np.where(dt > 0, piece_len / np.maximum(dt, TINY), 0.0)
    t_arr = np.zeros(n)  # arrival at each point
    np.cumsum(dt + hold[:-1], out=t_arr[1:])
    # a dwell is two samples at its point, arrival and departure, both at rest
    counts = 1 + (hold > 0)
    src = np.repeat(np.arange(n), counts)
    second = np.r_[False, src[1:] == src[:-1]]
    t_out = t_arr[src] + np.where(second, hold[src], 0.0)
    p = pts[src]
    nrm = toolpath.normals[src]
    feed = np.r_[speed[:1], speed][src]
    feed[hold[src] > 0] = 0.0
    if np.any(np.diff(t_out) <= 0):  # a piece of zero duration cannot be timed
        bad = int(np.flatnonzero(np.diff(t_out) <= 0)[0])
        raise PathError(f"{prog.source}: the program's feeds give no time to the piece ending at point {bad + 1}")
    seg = np.clip(np.searchsorted(toolpath.breaks, src, side="right") - 1, 0, toolpath.n_moves - 1)
    brk = np.searchsorted(src, toolpath.breaks)  # first sample of each break point
    brk[-1] = len(src) - 1
    th, ph = np.radians(recipe.tool.contact_angle_deg), np.radians(recipe.tool.tilt_angle_deg)
    if toolpath.meta.get("orientation") == "ab":  # A and B are the tool axis itself: no lead or tilt on top
        th = ph = 0.0
    fr = spin_frames(p, nrm, brk, recipe.path.spin, recipe.path.spin_ref, th, ph)
    s = toolpath.s_mm[src]
    f_mm_min = prog.feed_mm_min[np.arange(k0, k1 + 1)]
    f_mm_min = f_mm_min[~np.isnan(f_mm_min)]
    meta = {"pattern": "program", "timing": "program", "corner": motion.corner, "profile": "program",
            "feed_mm_s": float(np.max(f_mm_min) / S_PER_MIN) if len(f_mm_min) else float(recipe.motion.feed_mm_s),
            "programmed_feed_mm_s": float(np.max(f_mm_min) / S_PER_MIN) if len(f_mm_min) else float(recipe.motion.feed_mm_s),
            "accel_mm_s2": motion.accel_mm_s2, "jerk_mm_s3": motion.jerk_mm_s3, "moves": toolpath.n_moves,
            "duration_s": float(t_out[-1]), "length_mm": toolpath.length_mm, "tool": tool_meta(recipe.tool),
            "spin": recipe.path.spin}
    meta.update({k: v for k, v in toolpath.meta.items() if k not in meta})
    require_finite(t_out, p, fr.quats_wxyz, nrm, feed)
    return Trajectory.from_arrays(t_out, p, fr.quats_wxyz, feed, nrm, s_mm=s, segment=seg, meta=meta)
