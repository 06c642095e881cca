"""Path statistics: length, turns, cycle time, direction uniformity, removal uniformity, coverage."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from .._types import FloatArray
from ..tolerances import TOL
from .removal import dwell_map, footprint_size_mm, plane_axes

if TYPE_CHECKING:  # pragma: no cover
    from ..recipe import ToolSpec
    from ..trajectory.model import Trajectory


#: text of :attr:`PathStats.note` when the trajectory carries no tool and no footprint size was given
NO_TOOL_NOTE = ("removal, coverage and direction_local_r2 not computed: the trajectory carries no tool "
                "(a file from an older finplan or another program); give --footprint-mm (and --footprint), "
                "or run path stats on the recipe")


@dataclass(frozen=True)
class PathStats:
    """What ``finplan path stats`` reports; :data:`FIELDS` gives each figure's unit and meaning.

    length_mm, points, cycle_time_s : path length [mm], samples, duration [s].
    turns_30, turns_90 : vertices turning by at least 30 / 90 degrees (1 degree tolerance on 90).
    stops : planned stops: inner stretches where the speed is exactly 0 (not the path's ends).
    slow_time_frac : share of the cycle time spent below half the top speed (corner dwell).
    direction_global_r2 : length-weighted axial resultant |sum l e^(2i theta)| / sum l over the path
        (1 = all passes parallel, 0 = directions balanced).
    direction_local_r2 : the same per window of ``window_mm``, length-weighted mean.
    removal_cv, removal_pv_mean : coefficient of variation and peak-to-valley / mean of the
        removal depth over the interior (Preston, footprint ``footprint`` of size ``footprint_mm``).
    coverage_50, coverage_90 : share of the interior removing at least 50 % / 90 % of the mean.
    spacing_spread : (max - min) / mean of the pass gaps (zigzag) or cell sides (Hilbert, the worse
        direction) measured on the surface when the path was laid (``path.spacing``); None when the
        trajectory does not carry it (other patterns, files without it).
    note : why some figures are None (empty when all were computed); not one of :data:`FIELDS`.

    The removal figures, ``footprint``, ``footprint_mm``, ``window_mm`` and ``direction_local_r2``
    are None when neither the trajectory nor the caller gives the tool or the footprint's size.
    """

    length_mm: float
    points: int
    cycle_time_s: float
    turns_30: int
    turns_90: int
    stops: int
    slow_time_frac: float
    direction_global_r2: float
    direction_local_r2: float | None
    window_mm: float | None
    footprint: str | None
    footprint_mm: float | None
    removal_cv: float | None
    removal_pv_mean: float | None
    coverage_50: float | None
    coverage_90: float | None
    spacing_spread: float | None = None
    note: str = ""

    #: (key, unit, legend) of every figure, in the order of :meth:`to_dict`; unit "" for counts and
    #: text, "-" for ratios and shares (dimensionless)
    FIELDS: ClassVar[tuple[tuple[str, str, str], ...]] = (
        ("length_mm", "mm", "path length along the contact points"),
        ("points", "", "trajectory samples"),
        ("cycle_time_s", "s", "time to run the path as planned"),
        ("turns_30", "", "vertices where the path turns by 30 deg or more"),
        ("turns_90", "", "vertices where the path turns by 90 deg or more (1 deg tolerance)"),
        ("stops", "", "planned stops: places inside the path where the tool is at rest"),
        ("slow_time_frac", "-", "share of the cycle time spent below half the top speed"),
        ("direction_global_r2", "-", "alignment of the travel directions over the whole path "
                                     "(1 all parallel, 0 balanced)"),
        ("direction_local_r2", "-", "the same within windows of window_mm, length-weighted mean"),
        ("window_mm", "mm", "window of direction_local_r2 (twice the tool diameter)"),
        ("footprint", "", "removal footprint model: gaussian or flat pad"),
        ("footprint_mm", "mm", "footprint size: Gaussian sigma or flat-pad radius"),
        ("removal_cv", "-", "removal depth's coefficient of variation over the interior (0 = even)"),
        ("removal_pv_mean", "-", "removal depth's peak-to-valley over its mean, interior"),
        ("coverage_50", "-", "share of the interior removing at least 50 % of the mean depth"),
        ("coverage_90", "-", "share of the interior removing at least 90 % of the mean depth"),
        ("spacing_spread", "-", "(max - min) / mean of the zigzag pass gaps or Hilbert cell sides on the surface"),
    )

    def to_dict(self) -> dict[str, Any]:
        """The figures by key (:data:`FIELDS`' order; the note left out)."""
        return {key: getattr(self, key) for key, _, _ in self.FIELDS}

    def rows(self) -> list[tuple[str, Any, str, str]]:
        """(key, value, unit, legend) of every figure, for a text rendering."""
        return [(key, getattr(self, key), unit, legend) for key, unit, legend in self.FIELDS]


def _chords(points_mm: FloatArray) -> tuple[FloatArray, FloatArray]:
    d = np.diff(points_mm, axis=0)
    ln = np.sqrt((d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2])  # linalg.norm's sums, by columns
    keep = ln > TOL.turn_chord_mm
    return d[keep], ln[keep]


def turn_angles_rad(points_mm: Any) -> FloatArray:
    """(k,) turning angles between consecutive non-empty chords [rad]."""
    d, ln = _chords(np.asarray(points_mm, float))
    if len(d) < 2:
        return np.zeros(0)
    u = d / ln[:, None]
    return np.arccos(np.clip(np.einsum("ij,ij->i", u[:-1], u[1:]), -1.0, 1.0))


def direction_uniformity(points_mm: Any, normals: Any = None, window_mm: float = 8.0) -> tuple[float, float]:
    """Global and local length-weighted axial resultants R2 = |sum l e^(2i theta)| / sum l.

    theta is the chord direction in the plane perpendicular to the mean normal;
    the local value averages the windows of ``window_mm`` weighted by their length.
    """
    p = np.asarray(points_mm, float)
    axes = plane_axes(np.asarray(normals, float) if normals is not None else np.array([[0.0, 0.0, 1.0]]))
    uv = p @ axes[:2].T
    d = np.diff(uv, axis=0)
    ln = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])  # linalg.norm's sum, by columns
    keep = ln > TOL.null_vector
    d, ln = d[keep], ln[keep]
    mid = (0.5 * (uv[1:] + uv[:-1]))[keep]
    if ln.sum() <= 0:
        return 0.0, 0.0
    z = ln * np.exp(2j * np.arctan2(d[:, 1], d[:, 0]))
    glob = float(abs(z.sum()) / ln.sum())
    cell = np.floor((mid - mid.min(axis=0)) / window_mm).astype(np.int64)
    key = cell[:, 0] * (int(cell[:, 1].max()) + 1) + cell[:, 1]
    _, inv = np.unique(key, return_inverse=True)
    # per window, summed in the chords' order by bincount (as np.add.at did; a complex sum is its two parts')
    m = int(inv.max()) + 1
    zs = np.bincount(inv, weights=z.real, minlength=m) + 1j * np.bincount(inv, weights=z.imag, minlength=m)
    ls = np.bincount(inv, weights=ln, minlength=m)
    local = float(np.abs(zs).sum() / ls.sum())
    return glob, local


def count_stops(feed_mm_s: Any) -> int:
    """Planned stops of a sampled path: runs of samples at speed exactly 0, not touching its ends.

    The trajectory puts every planned stop at a sample with speed 0.0 exactly (a corner is
    reached at its move's start time); a run of zeros (a file's rounding of the samples next
    to a stop) is one stop.
    """
    v = np.asarray(feed_mm_s, float)
    rest = np.r_[False, v == 0.0, False]
    starts = np.flatnonzero(rest[1:] & ~rest[:-1])     # first sample of each run
    ends = np.flatnonzero(rest[:-1] & ~rest[1:]) - 1   # last sample of each run
    inner = (starts > 0) & (ends < len(v) - 1)
    return int(np.count_nonzero(inner))


def _spacing_spread(meta: Any) -> float | None:
    """The toolpath's measured spacing spread carried in a trajectory's meta (None when absent)."""
    v = meta.get("spacing_spread") if isinstance(meta, dict) else None
    return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None


def path_stats(tr: "Trajectory", tool: "ToolSpec | None" = None, footprint: str | None = None,
               footprint_mm: float | None = None, window_mm: float | None = None) -> PathStats:
    """Measure a trajectory.

    Parameters
    ----------
    tr : the trajectory.
    tool : the tool (footprint kind and size, diameter); default: the one the trajectory carries
        (:meth:`~finplan.trajectory.model.Trajectory.tool`, which files written by finplan keep).
    footprint : "gaussian" or "flat" (default: the tool's, else gaussian).
    footprint_mm : Gaussian sigma or flat-pad radius [mm] (default: the tool's,
        :func:`~finplan.metrics.removal.footprint_size_mm`).
    window_mm : window of the local direction uniformity (default: twice the tool diameter; without
        a tool, twice the diameter whose default footprint is ``footprint_mm``: 8 sigma or 4 radii).

    Without a tool (given or carried) and without ``footprint_mm`` nothing is assumed: the removal
    and coverage figures (and the local direction uniformity) are None, and ``note`` says why.
    """
    tool = tool or tr.tool()
    kind = footprint or (tool.footprint if tool is not None else "gaussian")
    if footprint_mm is None and tool is not None:
        footprint_mm = footprint_size_mm(tool, kind)
    win = window_mm
    if win is None and tool is not None:
        win = 2.0 * tool.diameter_mm
    elif win is None and footprint_mm is not None:  # the diameter of ToolSpec's default footprint
        win = 2.0 * (4.0 * footprint_mm if kind == "gaussian" else 2.0 * footprint_mm)
    ang = np.degrees(turn_angles_rad(tr.points_mm))
    v = tr.feed_mm_s
    dt = np.diff(tr.t_s)
    vm = 0.5 * (v[1:] + v[:-1])
    slow = float(dt[vm < 0.5 * v.max()].sum() / tr.duration_s) if tr.n > 1 and tr.duration_s > 0 else 0.0
    g, loc = direction_uniformity(tr.points_mm, tr.normals, win) if win is not None else \
        (direction_uniformity(tr.points_mm, tr.normals)[0], None)
    common = dict(length_mm=float(tr.length_mm), points=int(tr.n), cycle_time_s=float(tr.duration_s),
                  turns_30=int(np.count_nonzero(ang >= 30.0)), turns_90=int(np.count_nonzero(ang >= 89.0)),
                  stops=count_stops(v), slow_time_frac=slow, direction_global_r2=g, direction_local_r2=loc,
                  window_mm=None if win is None else float(win),
                  spacing_spread=_spacing_spread(tr.meta))
    if footprint_mm is None:
        return PathStats(**common, footprint=None, footprint_mm=None, removal_cv=None, removal_pv_mean=None,
                         coverage_50=None, coverage_90=None, note=NO_TOOL_NOTE)
    rm = dwell_map(tr, kind, footprint_mm)
    inner = rm.depth[rm.interior]
    if inner.size == 0:  # a path too small for an interior: use everything touched
        inner = rm.depth[rm.depth > 0]
    mean = float(inner.mean()) if inner.size else 0.0
    cv = float(inner.std() / mean) if mean > 0 else math.nan
    pv = float((inner.max() - inner.min()) / mean) if mean > 0 else math.nan
    cov50 = float(np.mean(inner >= 0.5 * mean)) if mean > 0 else 0.0
    cov90 = float(np.mean(inner >= 0.9 * mean)) if mean > 0 else 0.0
    return PathStats(**common, footprint=kind, footprint_mm=float(footprint_mm),
                     removal_cv=cv, removal_pv_mean=pv, coverage_50=cov50, coverage_90=cov90)
