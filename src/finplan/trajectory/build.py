"""Toolpath -> Trajectory: the time law along arc length, sampling, and tool orientation."""

from __future__ import annotations

import dataclasses

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from .._types import FloatArray
from ..tolerances import TOL
from ..units import deg2rad
from .model import Trajectory, require_finite
from .heap import populate_ahead
from .orientation import squad
from .timing import PathTiming, junction_speeds, time_moves

if TYPE_CHECKING:  # pragma: no cover
    from ..recipe import MotionSpec, PathSpec, Recipe, ToolSpec
    from ..toolpaths.model import Toolpath

#: most trajectory samples (sample_hz / sample_mm too fine for the path)
MAX_SAMPLES = 5_000_000


def feed_cap_mm_s(toolpath: "Toolpath", motion: "MotionSpec") -> float:
    """Programmed feed, lowered on curves so normal acceleration and jerk stay within the limits.

    Normal acceleration v^2 / rho <= A gives v <= sqrt(A rho); normal jerk
    v^3 / rho^2 <= J gives v <= (J rho^2)^(1/3) (NOTES.md, CNC practice).
    """
    v = motion.feed_mm_s
    rho = toolpath.meta.get("min_radius_mm")
    if rho:
        v = min(v, math.sqrt(motion.accel_mm_s2 * rho), (motion.jerk_mm_s3 * rho * rho) ** (1.0 / 3.0))
    return float(v)


def tool_meta(tool: "ToolSpec") -> dict[str, Any]:
    """What a trajectory file carries of its tool (``meta["tool"]``; :meth:`Trajectory.tool` reads it back).

    The footprint's sigma is resolved (:func:`finplan.metrics.removal.footprint_sigma_mm`), so a
    reader needs no default rule.
    """
    from ..metrics.removal import footprint_sigma_mm

    return {"diameter_mm": float(tool.diameter_mm), "footprint": tool.footprint,
            "footprint_sigma_mm": footprint_sigma_mm(tool), "contact_angle_deg": float(tool.contact_angle_deg),
            "tilt_angle_deg": float(tool.tilt_angle_deg), "length_mm": float(tool.length_mm)}


def time_toolpath(toolpath: "Toolpath", motion: "MotionSpec", deviation_mm: float | None = None,
                  speed_caps_mm_s: Any = None, accel_mm_s2: float | None = None, stop_at: Any = None) -> PathTiming:
    """The time law of a toolpath: one move per straight run, stopping or blending at corners.

    speed_caps_mm_s : (m,) float or None - cruise caps per move (the tool frame's angular limits,
        :func:`finplan.trajectory.spin.move_speed_caps`) [mm/s].
    accel_mm_s2 : the path acceleration, if lower than ``motion.accel_mm_s2`` [mm/s^2].
    stop_at : (m - 1,) bool or None - inner corners that must be stops even when blending
        (the frame turns in place there).
    """
    v = feed_cap_mm_s(toolpath, motion)
    lengths = toolpath.move_lengths_mm
    acc = motion.accel_mm_s2 if accel_mm_s2 is None else float(accel_mm_s2)
    vj = None
    if motion.corner == "blend" and toolpath.n_moves > 1:
        dev = deviation_mm if deviation_mm is not None else float(toolpath.meta.get("chord_tol_mm", TOL.chord_mm))
        vj = junction_speeds(toolpath.corner_rad, v, acc, dev)
        if stop_at is not None and np.any(stop_at):
            vj = np.where(stop_at, 0.0, vj)
    vmax: Any = v if speed_caps_mm_s is None else np.minimum(np.asarray(speed_caps_mm_s, float), v)
    return time_moves(lengths, vmax, acc, motion.jerk_mm_s3, motion.profile, vj)


def _moves_of_samples(toolpath: "Toolpath", s: FloatArray, corner_s: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The move of every sample and the sample index of every move end.

    ``move[p]`` is the last move starting at or before ``s[p]`` (clipped to the moves),
    ``brk[k]`` the first sample at or after corner k.  When the samples are the
    toolpath's own points with strictly increasing arc length these are read off
    ``toolpath.breaks``; otherwise (resampled, repeated points) by binary search.

    Returns (n,) int and (m + 1,) int.
    """
    m = toolpath.n_moves
    b = toolpath.breaks
    if s is toolpath.s_mm and len(s) > 1 and b[0] == 0 and b[-1] == len(s) - 1 and np.all(s[1:] > s[:-1]):
        move = np.empty(len(s), dtype=np.intp)
        move[:-1] = np.repeat(np.arange(m), np.diff(b))
        move[-1] = m - 1
        return move, np.asarray(b, dtype=np.intp)
    move = np.clip(np.searchsorted(corner_s, s, side="right") - 1, 0, m - 1)
    return move, np.searchsorted(s, corner_s)


def _merge_into(fixed: FloatArray, extra: FloatArray, gap: float) -> FloatArray:
    """The sorted union of ``fixed`` and the values of ``extra`` at least ``gap`` from every fixed one.

    fixed : (k,) float, strictly increasing; extra : (j,) float; same unit as ``gap``.
    A grid tick or a keyframe that falls (almost) on a corner is the corner: one sample,
    not two a rounding apart with different tool frames.
    """
    extra = np.asarray(extra, float)
    if len(fixed) == 0 or len(extra) == 0:
        return _sorted_unique(np.r_[fixed, extra])
    i = np.searchsorted(fixed, extra)
    lo = np.abs(extra - fixed[np.clip(i - 1, 0, len(fixed) - 1)])
    hi = np.abs(fixed[np.clip(i, 0, len(fixed) - 1)] - extra)
    return _sorted_unique(np.r_[fixed, extra[np.minimum(lo, hi) >= gap]])


def _sorted_unique(a: FloatArray) -> FloatArray:
    """``np.unique(a)`` of a fresh (k,) float array, by its own sort-and-compare, without the import of
    numpy.ma that ``np.unique`` makes (5 ms of every command).  NaN, or zeros of both signs (of which
    ``np.unique`` keeps one by its own rules), go to ``np.unique`` itself."""
    if len(a) == 0 or np.isnan(a).any():
        return np.unique(a)
    sign = np.signbit(a[a == 0.0])
    if sign.any() and not sign.all():
        return np.unique(a)
    a.sort()
    return a[np.r_[True, a[1:] != a[:-1]]]


def _strictly_increasing(t: FloatArray, fixed: Any) -> FloatArray:
    """(n,) bool: the samples to keep so that ``t`` strictly increases, every ``fixed`` one kept.

    ``t`` is non-decreasing; a sample not in ``fixed`` (int indices) whose time equals
    its predecessor's (or its successor's, when that one is fixed) is dropped.
    """
    keep = np.ones(len(t), dtype=bool)
    is_fixed = np.zeros(len(t), dtype=bool)
    is_fixed[np.asarray(fixed, dtype=np.intp)] = True
    same = np.flatnonzero(t[1:] <= t[:-1])  # pairs (i, i + 1) with equal times
    for i in same:
        keep[i + 1 if not is_fixed[i + 1] else i] = False
    return keep


#: the tool frame's limits where its orientation is executed and the recipe leaves them unset:
#: well inside a UR10's wrist (180 deg/s) and a five-axis head's usual rates
DEFAULT_ANG_SPEED_DEG_S = 90.0
DEFAULT_ANG_ACCEL_DEG_S2 = 360.0


def orientation_executed(recipe: "Recipe") -> bool:
    """Whether something follows the tool frame's orientation: a robot arm, five-axis output or a
    machine with its own joint kinematics.  A three-axis machine and the simulated cell do not."""
    return (getattr(recipe, "robot", None) is not None or bool(recipe.output.five_axis)
            or getattr(recipe.machine, "kinematics", "cartesian") != "cartesian")


def motion_for(recipe: "Recipe") -> "MotionSpec":
    """The recipe's motion with the angular limits resolved.

    ``motion.max_ang_speed_deg_s`` / ``max_ang_accel_deg_s2`` left unset (null) mean: the
    defaults above where the orientation is executed (:func:`orientation_executed`), unlimited
    where it is not (slowing a three-axis path for a rotation its machine never makes would only
    cost cycle time).  A value the recipe gives always applies.
    """
    m = recipe.motion
    if not orientation_executed(recipe):
        return m
    return dataclasses.replace(
        m, max_ang_speed_deg_s=DEFAULT_ANG_SPEED_DEG_S if m.max_ang_speed_deg_s is None else m.max_ang_speed_deg_s,
        max_ang_accel_deg_s2=DEFAULT_ANG_ACCEL_DEG_S2 if m.max_ang_accel_deg_s2 is None else m.max_ang_accel_deg_s2)


def _ang_limits(motion: "MotionSpec") -> tuple[float | None, float | None]:
    """The tool frame's angular speed [rad/s] and acceleration [rad/s^2] limits (None: unlimited)."""
    w = getattr(motion, "max_ang_speed_deg_s", None)
    a = getattr(motion, "max_ang_accel_deg_s2", None)
    return (None if w is None else deg2rad(w)), (None if a is None else deg2rad(a))


#: most angle between two samples of an in-place rotation at a corner (arc-length sampling) [rad]
ROTATION_STEP_RAD = math.radians(1.0)
#: planning rounds of a resampled path whose corner turns come out larger than planned
MAX_TURN_ROUNDS = 4


def build_trajectory(toolpath: "Toolpath", tool: "ToolSpec", motion: "MotionSpec",
                     path: "PathSpec | None" = None, move_caps_mm_s: Any = None) -> Trajectory:
    """Time, sample and orient a toolpath.

    Sampling: at ``motion.sample_hz`` (uniform in time), or ``motion.sample_mm``
    (uniform in arc length), or by default at the toolpath's points (spaced by
    the chord tolerance); corners are always samples.  Resampled points are
    evaluated on the surface again (exact for NURBS, the ray hit for meshes).

    Orientation: taught keyframes (``toolpath.quat_keys``, squad) where given, else
    ``path.spin`` (default ``minimal``; :mod:`finplan.trajectory.spin` has the convention:
    lead and tilt in the travel frame, then the spin about the final tool axis).

    Angular limits (``motion.max_ang_speed_deg_s``, ``motion.max_ang_accel_deg_s2``): each
    move's cruise speed is capped where the frame turns along it, the path acceleration is
    lowered where the frame's turn per mm would make a * dtheta/ds exceed the angular
    acceleration, and where the frame must still turn at a corner (``travel``, or a tool axis
    that steps there) the corner is a stop and the frame turns in place, timed by the angular
    trapezoid: the corner is then several samples at one point with zero feed, the first
    with the incoming frame, the last with the outgoing one.

    move_caps_mm_s : (m,) float or None - the caller's cruise cap of each move (a G-code
        program's own feeds, :mod:`finplan.toolpaths.program`) [mm/s].
    """
    from .spin import CORNER_TURN_MIN_RAD, interval_steps, move_speed_caps, path_accel_cap, spin_frames

    spin = path.spin if path is not None else "minimal"
    spin_ref = path.spin_ref if path is not None else None
    w_max, al_max = _ang_limits(motion)
    th, ph = deg2rad(tool.contact_angle_deg), deg2rad(tool.tilt_angle_deg)
    taught = toolpath.quat_keys is not None
    m = toolpath.n_moves

    def frames_on(pts: FloatArray, nrm: FloatArray, brk: Any, s: FloatArray) -> Any:
        if taught:
            from .spin import SpinFrames
            q = squad(toolpath.quat_keys[1], toolpath.quat_keys[0], s)  # hemisphere-continuous
            c = np.asarray(brk, dtype=np.intp)[1:-1]
            return SpinFrames(q, c, q[c], np.zeros(len(c)))
        return spin_frames(pts, nrm, brk, spin, spin_ref, th, ph)

    limited = w_max is not None or al_max is not None
    caps, accel, turn_plan, fr0 = None, None, np.zeros(max(m - 1, 0)), None
    if limited:
        fr0 = frames_on(toolpath.points_mm, toolpath.normals, toolpath.breaks, toolpath.s_mm)
        steps0 = interval_steps(fr0)
        caps = move_speed_caps(toolpath.s_mm, steps0, toolpath.breaks, feed_cap_mm_s(toolpath, motion), w_max, al_max)
        acc = path_accel_cap(toolpath.s_mm, steps0, motion.accel_mm_s2, al_max)
        accel = acc if acc < motion.accel_mm_s2 else None
        if len(fr0.turn_rad) == len(turn_plan):
            turn_plan = np.where(fr0.turn_rad > CORNER_TURN_MIN_RAD, fr0.turn_rad, 0.0)
    if move_caps_mm_s is not None:
        mc = np.asarray(move_caps_mm_s, float)
        caps = mc if caps is None else np.minimum(caps, mc)
    stop_at = turn_plan > 0
    resampled = motion.sample_hz is not None or motion.sample_mm is not None
    return _build_rest(toolpath, tool, motion, spin, taught, limited, resampled, caps, accel, stop_at, turn_plan,
                       w_max, al_max, frames_on, fr0)


def _own_frames(fr0: Any, toolpath: "Toolpath", smp: dict[str, Any]) -> Any:
    """The frames of the toolpath's own points (``fr0``, made for the angular limits) where the samples are
    those points, breaks and arc lengths (frames_on would make them again, the same bits), else None."""
    if fr0 is None or not (smp["pts"] is toolpath.points_mm and smp["nrm"] is toolpath.normals
                           and smp["s"] is toolpath.s_mm and np.array_equal(smp["brk"], toolpath.breaks)):
        return None
    return fr0


def _build_rest(toolpath: "Toolpath", tool: "ToolSpec", motion: "MotionSpec", spin: str, taught: bool, limited: bool,
                resampled: bool, caps: Any, accel: Any, stop_at: Any, turn_plan: FloatArray, w_max: Any, al_max: Any,
                frames_on: Any, fr0: Any) -> Trajectory:
    """:func:`build_trajectory` from the time law on."""
    timing = time_toolpath(toolpath, motion, speed_caps_mm_s=caps, accel_mm_s2=accel,
                           stop_at=stop_at if stop_at.any() else None)
    # the helper thread takes the page faults of the samples' arrays while they are made: a resampled path's
    # surface evaluated again at every sample, on this thread, for most of the plan's time; a path sampled at
    # its own points, its frames and times by the compiled passes
    populate = populate_ahead(_samples_about(motion, timing.duration_s, toolpath.length_mm) * HEAP_BYTES_PER_SAMPLE
                              if resampled else toolpath.n * HEAP_BYTES_PER_POINT)
    try:
        return _build_timed(toolpath, tool, motion, spin, taught, limited, resampled, caps, accel, stop_at,
                            turn_plan, w_max, al_max, frames_on, fr0, timing)
    finally:
        if populate is not None:
            populate.stop()


#: the heap a resampled trajectory's arrays take per sample, made present ahead of them in a one-shot
#: command (:func:`finplan.trajectory.heap.populate_ahead`): the order-8 die's trajectory faults in
#: 84,000-90,000 pages of 4 KiB for its 834,596 samples (412-440 B a sample)
HEAP_BYTES_PER_SAMPLE = 400
#: the same for a path sampled at its own points: the die STL's order 9 trajectory faults in 14,600-20,000
#: pages for its 262,144 points (228-312 B a point)
HEAP_BYTES_PER_POINT = 220


def _samples_about(motion: "MotionSpec", duration_s: float, length_mm: float) -> float:
    """About how many samples :func:`_sample` makes on a resampled path (corners left out)."""
    if motion.sample_hz is not None:
        return duration_s * float(motion.sample_hz)
    return length_mm / float(motion.sample_mm)


def _build_timed(toolpath: "Toolpath", tool: "ToolSpec", motion: "MotionSpec", spin: str, taught: bool,
                 limited: bool, resampled: bool, caps: Any, accel: Any, stop_at: Any, turn_plan: FloatArray,
                 w_max: Any, al_max: Any, frames_on: Any, fr0: Any, timing: Any) -> Trajectory:
    """:func:`build_trajectory` from the samples on (``timing``: the time law)."""
    from .spin import ANG_MARGIN, CORNER_TURN_MIN_RAD, rotation_time_s

    # a resampled path sees its corners' frames from other chords: plan the turns with a reserve
    turn_used = turn_plan * (1.0 + ANG_MARGIN) if resampled else turn_plan.copy()
    for _ in range(MAX_TURN_ROUNDS):
        dwell = rotation_time_s(turn_used, w_max, al_max) if limited else np.zeros_like(turn_used)
        smp = _sample(toolpath, motion, timing, dwell)
        duration_s = timing.duration_s
        if not limited:  # one round: the time law's segments (several arrays a move) are not needed again
            timing = None
        fr = _own_frames(fr0, toolpath, smp)
        if fr is None:
            fr = frames_on(smp["pts"], smp["nrm"], smp["brk"], smp["s"])
        actual = fr.turn_rad if len(fr.turn_rad) == len(turn_used) else np.zeros_like(turn_used)
        over = (actual > turn_used) & ((turn_used > 0) | (actual > CORNER_TURN_MIN_RAD))
        if not limited or not over.any():
            break
        turn_used = np.where(over, actual * (1.0 + ANG_MARGIN), turn_used)
        if np.any((turn_used > 0) & ~stop_at):  # a corner that now turns must be a stop too
            stop_at = stop_at | (turn_used > 0)
            timing = time_toolpath(toolpath, motion, speed_caps_mm_s=caps, accel_mm_s2=accel, stop_at=stop_at)
    else:  # pragma: no cover - the turns converge in a round or two
        from ..errors import InfeasiblePlanError
        raise InfeasiblePlanError("trajectory: the corners' in-place turns did not settle; "
                                  "try motion.sample_hz higher or no resampling")
    t, pts, nrm, s, move, v_mm_s, a_mm_s2 = (smp[k] for k in ("t", "pts", "nrm", "s", "move", "v", "a"))
    quats = fr.quats_wxyz
    n_turns = 0
    if limited and np.any(dwell > 0):
        t, pts, nrm, s, move, v_mm_s, a_mm_s2, quats, n_turns = _insert_turns(
            smp, fr, dwell, turn_used, w_max, al_max, motion)
    meta = {"pattern": toolpath.pattern, "profile": motion.profile, "corner": motion.corner,
            "feed_mm_s": float(feed_cap_mm_s(toolpath, motion)), "programmed_feed_mm_s": motion.feed_mm_s,
            "accel_mm_s2": motion.accel_mm_s2, "jerk_mm_s3": motion.jerk_mm_s3,
            "moves": toolpath.n_moves, "duration_s": float(duration_s + float(np.sum(dwell))),
            "length_mm": toolpath.length_mm, "tool": tool_meta(tool)}
    if limited:
        meta.update({"spin": "taught" if taught else spin, "max_ang_speed_deg_s": motion.max_ang_speed_deg_s,
                     "max_ang_accel_deg_s2": motion.max_ang_accel_deg_s2, "corner_turns": n_turns})
        if accel is not None:
            meta["path_accel_mm_s2"] = float(accel)
    elif not taught:
        meta["spin"] = spin
    meta.update({k: v for k, v in toolpath.meta.items() if k not in meta})
    require_finite(t, pts, quats, nrm, v_mm_s)
    return Trajectory.from_arrays(t, pts, quats, v_mm_s, nrm, s_mm=s, accel_mm_s2=a_mm_s2,
                                  segment=move, meta=meta)


def _dwell_shift(corner_t: FloatArray, dwell: FloatArray, tau: FloatArray) -> FloatArray:
    """(k,) real-time shift of path times ``tau``: the in-place turns of the corners reached at or before them.

    corner_t : (m + 1,) move start times on the time law [s]; dwell : (m - 1,) turn durations of the
    inner corners [s].  A corner's own sample (tau equal to its time) leaves after its turn.
    """
    cum = np.r_[0.0, np.cumsum(dwell)]
    j = np.searchsorted(corner_t[1:-1], tau, side="right")  # inner corners at or before tau
    return cum[j]


def _law_positions(s: FloatArray, move: Any, corner_s: FloatArray, move_s: FloatArray) -> FloatArray:
    """(n,) the time law's arc lengths [mm] of path arc lengths ``s`` (n,) in moves ``move`` (n,): the distance
    from the move's start on the path (none before it) from the move's start on the time law's scale, at most
    the move's end; corner_s, move_s (m + 1,) [mm].  Compiled where :mod:`finplan._fastgeom` is built (the
    same bits)."""
    fg = _fastgeom()
    if fg is not None and len(corner_s) >= 2 and len(move_s) == len(corner_s):
        from .timing import _pieces

        out = np.empty(len(s))
        sc, mc = np.ascontiguousarray(s, dtype=float), np.ascontiguousarray(move, dtype=np.int64)
        cc, ms = np.ascontiguousarray(corner_s, dtype=float), np.ascontiguousarray(move_s, dtype=float)
        _pieces(lambda pt: fg.law_positions(sc[pt[0]:pt[1]], mc[pt[0]:pt[1]], cc, ms, out[pt[0]:pt[1]]), len(s))
        return out
    ds = np.clip(s - corner_s[move], 0.0, None)
    return np.minimum(move_s[move] + ds, move_s[move + 1])


def _fastgeom() -> Any:
    """The compiled module as the time law sees it (:data:`finplan.trajectory.timing._fg`, None without it)."""
    from . import timing

    return timing._fg


def _sample(toolpath: "Toolpath", motion: "MotionSpec", timing: PathTiming, dwell: FloatArray) -> dict[str, Any]:
    """The samples of the moves: times on the time law (plus the turns' dwell), arc length, points, speed.

    Returns a dict of t (real time), tau (time-law time), s, pts, nrm, move, brk, v, a, and
    ``ticks`` (sample_hz: the real grid times that fall inside each corner's turn).
    """
    from ..errors import PathError

    m = toolpath.n_moves
    corner_s = toolpath.s_mm[toolpath.breaks]
    corner_t = timing.move_t_s
    has_dwell = bool(np.any(dwell > 0))
    # taught keyframes are always samples, like corners
    key_s = toolpath.quat_keys[0] if toolpath.quat_keys is not None else np.zeros(0)
    ticks: list[FloatArray] = []
    if motion.sample_hz is not None:
        total = timing.duration_s + float(np.sum(dwell))
        n = int(math.ceil(total * motion.sample_hz)) + 1
        if n > MAX_SAMPLES:
            raise PathError(f"motion.sample_hz: {motion.sample_hz:g} Hz over {total:.1f} s gives "
                            f"{n:,} samples, more than {MAX_SAMPLES:,}")
        gap = TOL.sample_merge / motion.sample_hz
        fixed = _merge_into(corner_t, timing.time_at(key_s), gap)
        grid = np.arange(n - 1) / motion.sample_hz
        if has_dwell:
            # real grid -> time-law times; the ticks inside a corner's turn become turn samples
            cum = np.r_[0.0, np.cumsum(dwell)]
            start = corner_t[1:-1] + cum[:-1]           # real start of each inner corner's turn
            j = np.searchsorted(start, grid, side="right")  # turns started at or before the tick
            inside = (j > 0) & (grid < np.r_[0.0, start + dwell][j] + gap)
            inside &= dwell[np.maximum(j - 1, 0)] > 0
            for k in np.flatnonzero(dwell > 0):
                tk = grid[inside & (j - 1 == k)] - start[k]
                ticks.append(tk[(tk > gap) & (tk < dwell[k] - gap)])
            grid = grid[~inside] - cum[j[~inside]]
        t = _merge_into(fixed, grid, gap)
        move = np.clip(np.searchsorted(corner_t, t, side="right") - 1, 0, m - 1)
        # arc length from the move's start on the time law's scale, then on the path's:
        # the corners land on the path's corners exactly, whatever the rounding of either sum
        ds = timing.evaluate(t).s_mm - timing.move_s_mm[move]
        s = np.clip(corner_s[move] + ds, corner_s[move], corner_s[move + 1])
        seg = None
        brk = np.searchsorted(t, corner_t)
    else:
        if motion.sample_mm is not None:
            n = int(math.ceil(toolpath.length_mm / motion.sample_mm)) + 1
            if n > MAX_SAMPLES:
                raise PathError(f"motion.sample_mm: {motion.sample_mm:g} mm over {toolpath.length_mm:.1f} mm "
                                f"gives {n:,} samples, more than {MAX_SAMPLES:,}")
            gap = TOL.sample_merge * motion.sample_mm
            s = _merge_into(_merge_into(corner_s, key_s, gap), np.linspace(0.0, toolpath.length_mm, n), gap)
        else:
            s = toolpath.s_mm
        move, brk = _moves_of_samples(toolpath, s, corner_s)
        # the time law's arc length from the move's start: a corner is at its move's start exactly
        t, seg = timing.segment_times(_law_positions(s, move, corner_s, timing.move_s_mm))
    brk = np.asarray(brk, dtype=np.intp).copy()
    brk[-1] = len(t) - 1
    # a corner is reached at its move's start time exactly (there a stop has speed 0.0 exactly)
    t[brk] = corner_t
    keep = _strictly_increasing(t, brk)
    if not keep.all():  # repeated points of the toolpath: one sample each
        corner = np.zeros(len(t), dtype=bool)
        corner[brk] = True
        t, s, move, corner = t[keep], s[keep], move[keep], corner[keep]
        seg = None if seg is None else seg[keep]
        brk = np.flatnonzero(corner)
    if motion.sample_hz is not None or motion.sample_mm is not None:
        pts, nrm = toolpath.locate(s)
    elif keep.all():
        pts, nrm = toolpath.points_mm, toolpath.normals
    else:
        pts, nrm = toolpath.points_mm[keep], toolpath.normals[keep]
    v_mm_s, a_mm_s2 = timing.speed_accel(t, hint=seg)
    v_mm_s[-1] = 0.0  # every time law ends at rest; integrated to its end, its speed is a rounding of 0
    real = t + _dwell_shift(corner_t, dwell, t) if has_dwell else t
    return {"t": real, "tau": t, "s": s, "pts": pts, "nrm": nrm, "move": move, "brk": brk, "v": v_mm_s,
            "a": a_mm_s2, "ticks": ticks, "corner_t": corner_t}


def _insert_turns(smp: dict[str, Any], fr: Any, dwell: FloatArray, turn_used: FloatArray, w_max: float | None,
                  al_max: float | None, motion: "MotionSpec") -> tuple[Any, ...]:
    """The samples with each turning corner's in-place rotation inserted before the corner sample.

    The turn starts at the corner's arrival (real time) with the incoming frame and ends at
    the corner sample with the outgoing one; between, samples at the grid ticks (sample_hz) or
    every :data:`ROTATION_STEP_RAD` at most, slerped on the angular trapezoid of the planned
    (not smaller than the actual) angle, at the corner's point with zero feed.
    """
    from .orientation import make_continuous, slerp
    from .spin import rotation_fraction, rotation_times_at

    t, q = smp["t"], fr.quats_wxyz
    brk = smp["brk"]
    cols = {k: smp[k] for k in ("pts", "nrm", "s", "move", "v", "a")}
    pieces_at: list[int] = []
    ins: list[dict[str, Any]] = []
    ticks = iter(smp["ticks"])
    for k in np.flatnonzero(dwell > 0):
        i = int(brk[k + 1])  # the corner sample of inner corner k
        t_arr = float(t[i] - dwell[k])
        if motion.sample_hz is not None:
            tk = next(ticks)
            f = rotation_fraction(tk, turn_used[k], w_max, al_max)
        else:
            nstep = max(1, int(math.ceil(turn_used[k] / ROTATION_STEP_RAD)))
            f = np.arange(1, nstep) / nstep
            tk = rotation_times_at(f, turn_used[k], w_max, al_max)
        f = np.r_[0.0, f]
        tk = np.r_[0.0, tk]
        qk = slerp(np.repeat(fr.in_wxyz[k:k + 1], len(f), axis=0), np.repeat(q[i:i + 1], len(f), axis=0), f)
        pieces_at.append(i)
        ins.append({"t": t_arr + tk, "q": qk, "pts": np.repeat(cols["pts"][i:i + 1], len(f), axis=0),
                    "nrm": np.repeat(cols["nrm"][i:i + 1], len(f), axis=0), "s": np.full(len(f), cols["s"][i]),
                    "move": np.full(len(f), int(cols["move"][i])), "v": np.zeros(len(f)),
                    "a": np.zeros(len(f))})
    at = np.asarray(pieces_at, dtype=np.intp)
    counts = np.array([len(d["t"]) for d in ins])
    out = {}
    for key, base in (("t", t), ("q", q), ("pts", cols["pts"]), ("nrm", cols["nrm"]), ("s", cols["s"]),
                      ("move", cols["move"]), ("v", cols["v"]), ("a", cols["a"])):
        out[key] = np.insert(base, np.repeat(at, counts), np.concatenate([d[key] for d in ins]), axis=0)
    qq = out["q"]
    if np.any(np.einsum("ij,ij->i", qq[1:], qq[:-1]) < 0):
        qq = make_continuous(qq)
    return (out["t"], out["pts"], out["nrm"], out["s"], out["move"], out["v"], out["a"], qq, len(at))
