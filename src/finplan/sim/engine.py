"""``simulate(trajectory, process, tool, seed)``: force loop, removal, roughness, metrics.

The pieces: :mod:`finplan.sim.cell` (the compiled force loop),
:mod:`finplan.sim.removal` (Preston removal map), :mod:`finplan.sim.roughness`
(the height-map patch), :mod:`finplan.sim.metrics`.  Deterministic: every
random draw comes from ``numpy.random.default_rng(seed)`` streams.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import InputError, ProjectionError
from ..tolerances import TOL
from . import metrics as M
from .cell import LEAN_FIELDS, CellRun, LeanCellRun, run_cell
from .removal import (RemovalMap, footprint_of, map_plan, removal_along_path, removal_map, removal_map_on,
                      removal_samples, sample_plan)
from .roughness import PatchResult, patch_sample_s, process_patch
from .spec import ProcessSpec

#: summary.json keys of SPEC.md, in this order, then the extras
SUMMARY_KEYS = ("force_mean_n", "force_std_n", "force_pp_n", "force_max_abs_error_n", "overshoot_pct",
                "delay_time_s", "rise_time_s", "response_time_s", "removal_mean_um", "removal_cv",
                "sa_before_um", "sa_after_um", "ra_um", "duration_s", "wall_s")


@dataclass
class SimResult:
    """What :func:`simulate` gives back.

    summary : SPEC.md keys plus extras (offset_n, sq_after_um, ra_x_um, ra_y_um, est_mae_n, ...).
    trace : column -> (m,) array at ``process.trace_hz`` (``t_s`` first).
    run : the full-rate force loop (:class:`~finplan.sim.cell.CellRun`).
    removal : the removal map over the path; patch : the roughness patch (None if not simulated).
    """

    summary: dict[str, float]
    trace: dict[str, np.ndarray]
    run: CellRun
    removal: RemovalMap | None = None
    patch: PatchResult | None = None
    removal_along_um: np.ndarray = field(default_factory=lambda: np.zeros(0))


def check_inside(trajectory: Any, bounds_mm: Any, tol_mm: float = TOL.on_surface_mm) -> None:
    """Raise ProjectionError if a trajectory point leaves the surface's xy bounds."""
    b = np.asarray(bounds_mm, float)
    xy = trajectory.points_mm[:, :2]
    span = float(np.max(b[1, :2] - b[0, :2])) if b.size else 0.0
    tol = max(tol_mm, TOL.size_rel * span)
    out = np.nonzero((xy < b[0, :2] - tol).any(axis=1) | (xy > b[1, :2] + tol).any(axis=1))[0]
    if len(out):
        i = int(out[0])
        p = trajectory.points_mm[i]
        raise ProjectionError(
            f"trajectory leaves the surface patch at t = {trajectory.t_s[i]:.3f} s (sample {i}): point "
            f"({p[0]:.3f}, {p[1]:.3f}) mm is outside the surface's xy bounds "
            f"[{b[0, 0]:.3f}, {b[1, 0]:.3f}] x [{b[0, 1]:.3f}, {b[1, 1]:.3f}] mm")


def _contact_steps(t_s: np.ndarray, cmd_n: np.ndarray, t_contact_s: float) -> "slice | np.ndarray":
    """The steps of the contact phase, ``(t >= t_contact) & (cmd > 0)``: as a slice when they are the
    steps from the first one on (t increases; the command positive from there), else the boolean mask."""
    i = int(np.searchsorted(t_s, t_contact_s, side="left"))
    if i >= len(t_s):
        return slice(0, 0)
    if float(np.min(cmd_n[i:])) > 0:
        return slice(i, None)
    return (t_s >= t_contact_s) & (cmd_n > 0)


def _hugepage_switch() -> Any:
    """numpy's switch of ``madvise(MADV_HUGEPAGE)`` on its large arrays (None where this numpy has none):
    :func:`finplan.trajectory.heap.hugepage_switch`, the one the one-shot commands use."""
    from ..trajectory.heap import hugepage_switch

    return hugepage_switch()


@contextlib.contextmanager
def small_pages() -> Any:
    """numpy's arrays made without ``madvise(MADV_HUGEPAGE)`` inside the block (the previous setting back
    after it), unless the user chose one with ``NUMPY_MADVISE_HUGEPAGE``.

    A run's arrays are written once, in order: with transparent huge pages on request (Linux's usual
    ``defrag = madvise``), each 2 MB page of a new array is compacted for and zeroed by the kernel at its
    first touch, which measured here as most of a long run's system time (``finplan run`` of seed 001 over
    323 simulated seconds: 0.50 s of system time with huge pages, 0.18 s without; the same bytes out).
    """
    switch = None if "NUMPY_MADVISE_HUGEPAGE" in os.environ else _hugepage_switch()
    if switch is None:
        yield
        return
    before = switch(False)
    try:
        yield
    finally:
        switch(bool(before))


def _patch_center(trajectory: Any) -> tuple[float, float]:
    xy = trajectory.points_mm[:, :2]
    mid = 0.5 * (xy.min(axis=0) + xy.max(axis=0))
    i = int(np.argmin(np.hypot(xy[:, 0] - mid[0], xy[:, 1] - mid[1])))
    return float(xy[i, 0]), float(xy[i, 1])


def simulate(trajectory: Any, process: ProcessSpec | None = None, tool: Any = None, seed: int = 0, *,
             bounds_mm: Any = None, duration_s: float | None = None, roughness: bool = True,
             python: bool = False) -> SimResult:
    """Run the virtual cell along ``trajectory``.

    Parameters
    ----------
    trajectory : :class:`~finplan.trajectory.model.Trajectory` - the planned, timed path.
    process : the recipe's ``process`` section (default: ``ProcessSpec()``).
    tool : the recipe's ``tool`` section (diameter_mm, footprint, footprint_sigma_mm); default ``ToolSpec()``.
    seed : seed of every random draw (noise, vibration phase, roughness field, scratches).
    bounds_mm : (2, 3) surface bounding box; a trajectory leaving its xy box is an error.
    duration_s : simulated time (default: process.duration_s, else the trajectory's).
    roughness : simulate the height-map patch (Sa, Ra); False leaves them NaN.
    python : use the plain-Python force loop (slow reference).

    Returns
    -------
    SimResult

    Raises
    ------
    UnknownNameError, RecipeError, LimitError, ProjectionError (exit 2); SimulationDivergedError (exit 1).
    """
    from .pages import OneBlasThread

    with small_pages(), OneBlasThread():
        return _simulate(trajectory, process, tool, seed, bounds_mm, duration_s, roughness, python)


def _simulate(trajectory: Any, process: ProcessSpec | None, tool: Any, seed: int, bounds_mm: Any,
              duration_s: float | None, roughness: bool, python: bool) -> SimResult:
    """:func:`simulate`'s body."""
    wall0 = time.perf_counter()
    process = process or ProcessSpec()
    if tool is None:
        from ..recipe import ToolSpec

        tool = ToolSpec()
    if trajectory.n < 2:
        raise InputError(f"trajectory: needs at least 2 samples to simulate, got {trajectory.n}")
    if bounds_mm is not None:
        check_inside(trajectory, bounds_mm)
    ss = np.random.SeedSequence(seed)
    s_cell, s_patch = (int(s.generate_state(1)[0]) for s in ss.spawn(2))
    # a lean run: the rows only the trace needs (sensor signal, z command and position, drive, notch) kept at
    # the trace's rate (the run's other rows, and these in full when asked for, are the same bits)
    fp = footprint_of(tool)
    rm = process.removal
    # what needs the path only (the removal samples' points, speeds and directions, the map's grid and the
    # footprint's spectrum, the patch's centre): made by the thread that made the loop's inputs, once they
    # are made, while the loop goes on (where they are made on a thread of their own; else below)
    pre = _PathWork(trajectory, fp, rm, roughness)
    run = run_cell(trajectory, process, s_cell, duration_s, python=python,
                   out_stride=trace_step(process.rate_hz, process.trace_hz), beside=pre)

    # the removal map over the path: on a helper thread where a second CPU may be used (its FFTs and numpy's
    # passes run without the GIL), while this one takes the force statistics and the roughness patch (the
    # same values either way: each stage reads the run and writes only its own arrays)
    stage = _Stage(_removal_stage, run, trajectory, fp, rm, pre, threaded=len(run.t_s) >= STAGE_THREAD_STEPS)
    try:
        summary, patch = _force_and_patch(run, trajectory, process, fp, rm, s_patch, roughness, pre)
    except BaseException:
        stage.join()
        raise
    rmap, depth = stage.result()
    r_mean = float(np.mean(depth)) if depth.size else math.nan
    r_cv = float(np.std(depth) / r_mean) if depth.size and r_mean > 0 else math.nan
    summary["removal_mean_um"] = r_mean
    summary["removal_cv"] = r_cv
    trace = make_trace(run, process.trace_hz)
    summary["wall_s"] = time.perf_counter() - wall0
    return SimResult(summary, trace, run, rmap, patch, depth)


#: control steps of a run from which the removal map is made on a helper thread (when a CPU is free for it)
STAGE_THREAD_STEPS = 100_000


class _Stage:
    """``fn(*args)`` run on a thread of its own (``threaded`` and a second CPU: :func:`sim.pages.helper_cpus`),
    else here and now; :meth:`result` gives its value or raises its exception in the caller's thread."""

    def __init__(self, fn: Any, *args: Any, threaded: bool = True) -> None:
        self._out: Any = None
        self._exc: BaseException | None = None
        self._thread = None
        from .pages import helper_cpus

        if threaded and helper_cpus() >= 2:
            import threading

            self._thread = threading.Thread(target=self._run, args=(fn, args), name="finplan-removal",
                                            daemon=True)
            self._thread.start()
        else:
            self._out = fn(*args)  # here, in the order the stages always ran: the map first

    def _run(self, fn: Any, args: tuple) -> None:
        try:
            self._out = fn(*args)
        except BaseException as exc:  # raised in the caller's thread by result()
            self._exc = exc

    def join(self) -> None:
        """Wait for the thread (if any) to end."""
        if self._thread is not None:
            self._thread.join()
            self._thread = None

    def result(self) -> Any:
        self.join()
        if self._exc is not None:
            raise self._exc
        return self._out


def _map_step_mm(fp: Any, rm: Any) -> float:
    """The removal map's samples' longest travel [mm]."""
    return max(min(rm.map_cell_mm, fp.sigma_mm / 4.0), 0.02)


def _patch_step_mm(fp: Any, rm: Any) -> float:
    """The roughness patch's samples' longest travel [mm]."""
    return max(min(fp.sigma_mm / 10.0, 0.1), rm.resolution_um / 1000.0)


class _PathWork:
    """The part of the removal and patch stages that needs the path only, made from a lean run's
    :class:`~finplan.sim.cell.PathView` on the thread that made the loop's inputs (``run_cell``'s
    ``beside``), the removal's part first; :meth:`removal` and :meth:`patch` wait for their part (None:
    not made, the stage makes it itself, the same values)."""

    def __init__(self, trajectory: Any, fp: Any, rm: Any, roughness: bool) -> None:
        import threading

        self.args = (trajectory, fp, rm, roughness)
        self.claimed = False
        self._parts: dict[str, Any] = {}
        self._events = {"removal": threading.Event(), "patch": threading.Event()}

    def claim(self) -> None:
        """Taken by the inputs' thread: the parts will come (or None)."""
        self.claimed = True

    def gather_plans(self, n: int, dt: float, vmax_mm_s: float) -> list[tuple[int, int]]:
        """The groupings (m, nb) whose samples' middle steps :meth:`__call__` will ask the view for, for a run
        of n steps of dt [s] whose path speed peaks at ``vmax_mm_s`` (the removal's, then the patch's)."""
        from .removal import sample_grouping

        trajectory, fp, rm, roughness = self.args
        plans = [sample_grouping(n, dt, vmax_mm_s, _map_step_mm(fp, rm))]
        if roughness:
            v_top = float(np.max(trajectory.feed_mm_s))
            plans.append(sample_grouping(n, dt, vmax_mm_s, _patch_step_mm(fp, rm),
                                         patch_sample_s(rm, fp.diameter_mm, v_top)))
        return plans

    def _wait(self, name: str) -> Any:
        if not self.claimed:
            return None
        self._events[name].wait()
        return self._parts.get(name)

    def removal(self) -> "tuple[Any, Any] | None":
        """(the removal samples' :class:`~finplan.sim.removal.SamplePlan`, the map's MapPlan), or None."""
        return self._wait("removal")

    def patch(self) -> "tuple[Any, Any] | None":
        """(the patch's centre, its samples' SamplePlan), or None."""
        return self._wait("patch")

    def __call__(self, view: Any) -> None:
        try:
            if view is not None:
                self._make(view)
        except Exception:  # noqa: BLE001 - the stages make what is missing themselves (and raise its error)
            pass
        finally:
            for ev in self._events.values():
                ev.set()

    def _make(self, view: Any) -> None:
        trajectory, fp, rm, roughness = self.args
        if view.rows:
            vmax = float(np.max(view.speed_mm_s)) if len(view.t_s) else 0.0
            speed = view.speed_mm_s
        else:  # the speed row was a ring: the maker's largest speed and block means
            vmax, speed = float(view.vmax_mm_s), None
        plan = sample_plan(view.t_s, None, speed, None, fp.diameter_mm, rm.spindle_rpm,
                           step_mm=_map_step_mm(fp, rm), path_at=view.path_at, vmax_mm_s=vmax,
                           block_speeds=view.block_speeds)
        self._parts["removal"] = (plan, map_plan(plan, fp, rm.map_cell_mm))
        self._events["removal"].set()
        if roughness:
            center = rm.patch_center_mm or _patch_center(trajectory)
            v_top = float(np.max(trajectory.feed_mm_s))
            self._parts["patch"] = (center, sample_plan(
                view.t_s, None, speed, None, fp.diameter_mm, rm.spindle_rpm, step_mm=_patch_step_mm(fp, rm),
                max_dt_s=patch_sample_s(rm, fp.diameter_mm, v_top), path_at=view.path_at, vmax_mm_s=vmax,
                block_speeds=view.block_speeds))


def _removal_stage(run: CellRun, trajectory: Any, fp: Any, rm: Any,
                   pre: "_PathWork | None" = None) -> tuple[RemovalMap, np.ndarray]:
    """The removal map over the path and the removal depth along it (:func:`simulate`'s removal figures);
    ``pre`` : the path's part made beforehand, if any (the same values)."""
    part = pre.removal() if pre is not None else None
    if part is not None:
        samples = part[0].samples(run.force_n)
        rmap = removal_map_on(part[1], samples, rm.preston_mm2_n)
    else:
        samples = removal_samples(run.t_s, run.force_n, None, run.speed_mm_s, None, fp.diameter_mm,
                                  rm.spindle_rpm, step_mm=_map_step_mm(fp, rm), path_at=run.path_at)
        rmap = removal_map(samples, fp, rm.preston_mm2_n, rm.map_cell_mm)
    depth = removal_along_path(rmap, trajectory.points_mm, trajectory.s_mm, margin_mm=fp.radius_mm)
    return rmap, depth


def _force_and_patch(run: CellRun, trajectory: Any, process: ProcessSpec, fp: Any, rm: Any, s_patch: int,
                     roughness: bool, pre: "_PathWork | None" = None) -> tuple[dict[str, float], PatchResult | None]:
    """The summary's force, step and roughness figures (the removal figures NaN until the map is made), and
    the roughness patch (None without ``roughness``)."""
    t, f, cmd = run.t_s, run.force_n, run.force_cmd_n
    sm, t_contact, stats, est_mae, est_max = _force_figures(t, f, cmd, run.force_est_n, process)

    patch = None
    if roughness:
        part = pre.patch() if pre is not None else None
        if part is not None:
            center = part[0]
            psamples = part[1].samples(f)
        else:
            center = rm.patch_center_mm or _patch_center(trajectory)
            v_top = float(np.max(trajectory.feed_mm_s))  # at least the path speed of every step (interpolated)
            psamples = removal_samples(t, f, None, run.speed_mm_s, None, fp.diameter_mm, rm.spindle_rpm,
                                       step_mm=_patch_step_mm(fp, rm),
                                       max_dt_s=patch_sample_s(rm, fp.diameter_mm, v_top), path_at=run.path_at)
        patch = process_patch(psamples, fp, rm, center, np.random.default_rng(s_patch))
        if rm.patch_center_mm is not None and patch.passes == 0:
            raise InputError(f"process.removal.patch_center_mm: the trajectory never passes over the roughness "
                             f"patch at ({center[0]:g}, {center[1]:g}) mm")
    nan = math.nan
    summary: dict[str, float] = {
        **stats,
        "overshoot_pct": sm.overshoot_pct, "delay_time_s": sm.delay_time_s, "rise_time_s": sm.rise_time_s,
        "response_time_s": sm.response_time_s,
        "removal_mean_um": nan, "removal_cv": nan,
        "sa_before_um": patch.sa_before_um if patch else nan, "sa_after_um": patch.sa_after_um if patch else nan,
        "ra_um": patch.ra_um if patch else nan,
        "duration_s": float(t[-1] + 1.0 / run.rate_hz),
        "wall_s": 0.0,
        # extras
        "offset_n": sm.offset_n,
        "sq_after_um": patch.sq_after_um if patch else nan,
        "ra_x_um": patch.ra_x_um if patch else nan, "ra_y_um": patch.ra_y_um if patch else nan,
        "patch_passes": float(patch.passes) if patch else nan,
        "est_mae_n": est_mae, "est_max_abs_error_n": est_max,
        "contact_start_s": float(t_contact),
        "force_limit_n": float(run.info["max_force_n"]),
        "rate_hz": float(run.rate_hz), "steps": float(len(t)),
    }
    return summary, patch


def _force_figures(t: np.ndarray, f: np.ndarray, cmd: np.ndarray, est: np.ndarray, process: ProcessSpec,
                   compiled: bool = True) -> tuple[M.StepMetrics, float, dict[str, float], float, float]:
    """The step figures, the start of the contact phase [s], the force statistics over it and the mean and
    largest |estimate - force| over it [N]: by two compiled passes (:func:`finplan.sim.reduce.step_figures`,
    :func:`~finplan.sim.reduce.contact_stats`, the same bits), or by numpy (``compiled=False``, the
    reference, and wherever the compiled passes do not vouch for numpy's bits)."""
    from . import reduce as R

    fast = compiled and R.HAVE_NUMBA and all(
        isinstance(a, np.ndarray) and a.dtype == np.float64 and a.ndim == 1 and a.flags.c_contiguous
        and a.shape == t.shape for a in (t, f, cmd, est))
    sm = _step_figures(t, f, cmd, process.step_s) if fast else M.step_metrics(t, f, cmd, process.step_s)
    t_contact = sm.t_contact_s
    if math.isnan(t_contact):
        t_contact = process.step_s + 0.1 * (t[-1] - process.step_s)
    t_contact += process.settle_s
    if fast:
        i = int(np.searchsorted(t, t_contact, side="left"))
        o = np.empty(5)
        if i < len(t) and R.contact_stats(f, cmd, est, i, o):
            fc = f[i:]
            stats = {"force_mean_n": float(o[0]), "force_std_n": float(o[1]),
                     "force_pp_n": float(np.max(fc) - np.min(fc)), "force_max_abs_error_n": float(o[2])}
            return sm, float(t_contact), stats, float(o[3]), float(o[4])
    mask = _contact_steps(t, cmd, t_contact)
    stats = M.force_stats(f, cmd, mask)
    est_err = est[mask] - f[mask]
    np.abs(est_err, out=est_err)
    nan = math.nan
    return (sm, float(t_contact), stats, float(np.mean(est_err)) if est_err.size else nan,
            float(np.max(est_err)) if est_err.size else nan)


def _step_figures(t: np.ndarray, f: np.ndarray, cmd: np.ndarray, step_s: float) -> M.StepMetrics:
    """:func:`finplan.sim.metrics.step_metrics` (the same bits) without its arrays: the crossings searched
    by a compiled loop up to the last one, the tail's mean by numpy's pairwise sum compiled, the largest
    y = (f - f0) / step from the largest (or, for a negative step, the smallest) force (y is monotonic in
    the force, rounding included)."""
    from . import reduce as R

    nan = math.nan
    n = len(t)
    i0 = int(np.searchsorted(t, step_s - TOL.time_s))
    if i0 >= n - 1:
        return M.StepMetrics(nan, nan, nan, nan, nan, nan)
    f0 = float(f[max(i0 - 1, 0)]) if i0 > 0 else 0.0
    target = float(cmd[-1])
    step = target - f0
    lo = int(0.8 * n)
    offset = float(R.tail_mean(f, lo) - target) if n - lo > 0 else nan
    if abs(step) < TOL.force_n:
        return M.StepMetrics(nan, nan, nan, 0.0, offset, float(t[i0]))
    o = np.empty(3)
    R.step_crossings(t, f, i0, f0, step, o)
    delay, t10, t90 = float(o[0]), float(o[1]), float(o[2])
    rise = t90 - t10
    fx = np.max(f[i0:]) if step > 0 else np.min(f[i0:])
    ymax = (fx - f0) / step
    over = max(0.0, float(ymax) - 1.0) * 100.0
    return M.StepMetrics(delay, rise, delay + rise, over, offset, float(t[i0]) + t90 if not math.isnan(t90) else nan)


def trace_step(rate_hz: float, trace_hz: float | None) -> int:
    """Control steps per trace row (1: every step)."""
    return 1 if trace_hz is None else max(1, int(round(rate_hz / trace_hz)))


def make_trace(run: CellRun, trace_hz: float | None) -> dict[str, np.ndarray]:
    """The trace columns at ``trace_hz`` (every control step if None)."""
    step = trace_step(run.rate_hz, trace_hz)
    sl = slice(0, None, step)
    kept = run.trace_rows(step) if isinstance(run, LeanCellRun) else None
    if kept is None:  # a full-rate run: every row sampled here
        kept = {name: getattr(run, name)[sl] for name in LEAN_FIELDS + ("surface_err_mm",)}
        kept.update(x_mm=run.xy_mm[sl, 0], y_mm=run.xy_mm[sl, 1])
    return {
        "t_s": run.t_s[sl], "force_n": run.force_n[sl], "force_cmd_n": run.force_cmd_n[sl],
        "force_est_n": run.force_est_n[sl], "z_cmd_mm": kept["z_cmd_mm"], "z_mm": kept["z_mm"],
        "force_meas_n": kept["force_meas_n"], "drive_n": kept["drive"], "notch_hz": kept["notch_hz"],
        "surface_err_mm": kept["surface_err_mm"], "x_mm": kept["x_mm"], "y_mm": kept["y_mm"],
    }
