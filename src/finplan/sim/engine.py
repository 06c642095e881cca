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
from .removal import RemovalMap, footprint_of, removal_along_path, removal_map, removal_samples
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
    run = run_cell(trajectory, process, s_cell, duration_s, python=python,
                   out_stride=trace_step(process.rate_hz, process.trace_hz))

    # the removal map over the path: on a helper thread where a second CPU may be used (its FFTs and numpy's
    # passes run without the GIL), while this one takes the force statistics and the roughness patch (the
    # same values either way: each stage reads the run and writes only its own arrays)
    fp = footprint_of(tool)
    rm = process.removal
    stage = _Stage(_removal_stage, run, trajectory, fp, rm, threaded=len(run.t_s) >= STAGE_THREAD_STEPS)
    try:
        summary, patch = _force_and_patch(run, trajectory, process, fp, rm, s_patch, roughness)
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


def _removal_stage(run: CellRun, trajectory: Any, fp: Any, rm: Any) -> tuple[RemovalMap, np.ndarray]:
    """The removal map over the path and the removal depth along it (:func:`simulate`'s removal figures)."""
    samples = removal_samples(run.t_s, run.force_n, None, run.speed_mm_s, None, fp.diameter_mm,
                              rm.spindle_rpm, step_mm=max(min(rm.map_cell_mm, fp.sigma_mm / 4.0), 0.02),
                              path_at=run.path_at)
    rmap = removal_map(samples, fp, rm.preston_mm2_n, rm.map_cell_mm)
    depth = removal_along_path(rmap, trajectory.points_mm, trajectory.s_mm, margin_mm=fp.radius_mm)
    return rmap, depth


def _force_and_patch(run: CellRun, trajectory: Any, process: ProcessSpec, fp: Any, rm: Any, s_patch: int,
                     roughness: bool) -> tuple[dict[str, float], PatchResult | None]:
    """The summary's force, step and roughness figures (the removal figures NaN until the map is made), and
    the roughness patch (None without ``roughness``)."""
    t, f, cmd = run.t_s, run.force_n, run.force_cmd_n
    sm = M.step_metrics(t, f, cmd, process.step_s)
    t_contact = sm.t_contact_s
    if math.isnan(t_contact):
        t_contact = process.step_s + 0.1 * (t[-1] - process.step_s)
    t_contact += process.settle_s
    mask = _contact_steps(t, cmd, t_contact)
    stats = M.force_stats(f, cmd, mask)
    est_err = run.force_est_n[mask] - f[mask]
    np.abs(est_err, out=est_err)

    patch = None
    if roughness:
        center = rm.patch_center_mm or _patch_center(trajectory)
        v_top = float(np.max(trajectory.feed_mm_s))  # at least the path speed of every step (interpolated)
        psamples = removal_samples(t, f, None, run.speed_mm_s, None, fp.diameter_mm, rm.spindle_rpm,
                                   step_mm=max(min(fp.sigma_mm / 10.0, 0.1), rm.resolution_um / 1000.0),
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
        "est_mae_n": float(np.mean(est_err)) if est_err.size else nan,
        "est_max_abs_error_n": float(np.max(est_err)) if est_err.size else nan,
        "contact_start_s": float(t_contact),
        "force_limit_n": float(run.info["max_force_n"]),
        "rate_hz": float(run.rate_hz), "steps": float(len(t)),
    }
    return summary, patch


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
