"""The timed, oriented trajectory that program writers and backends consume."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any

import numpy as np

from .._types import FloatArray, IntArray

if TYPE_CHECKING:  # pragma: no cover
    from ..recipe import ToolSpec


def require_finite(t_s: Any, points_mm: Any, quats_wxyz: Any, normals: Any, feed_mm_s: Any) -> None:
    """Raise :class:`~finplan.errors.PathError` at the first sample with a value that is not finite.

    The last line of defence before any writer or backend sees a planned trajectory: a NaN
    orientation (a surface normal that is undefined there) would be written as ``Anan Bnan``
    or an empty CSV field.  Arrays: t_s (n,) [s], points_mm (n, 3) [mm], quats_wxyz (n, 4) [-],
    normals (n, 3) [-], feed_mm_s (n,) [mm/s].
    """
    from ..errors import PathError

    cols = (("time", t_s), ("point", points_mm), ("tool orientation", quats_wxyz), ("surface normal", normals),
            ("feed", feed_mm_s))
    if all(np.isfinite(np.asarray(values, float)).all() for _, values in cols):
        return
    n = len(np.asarray(t_s))
    bad = np.zeros(n, dtype=bool)
    for _, values in cols:
        bad |= ~np.isfinite(np.asarray(values, float).reshape(n, -1)).all(axis=1)
    i = int(np.argmax(bad))
    what = [name for name, values in cols if not np.isfinite(np.asarray(values, float).reshape(n, -1)[i]).all()]
    at = np.asarray(points_mm, float)[i]
    where = f" at {np.round(at, 4).tolist()} mm" if np.isfinite(at).all() else ""
    raise PathError(f"trajectory: sample {i}{where}: the {' and '.join(what)} {'is' if len(what) == 1 else 'are'} "
                    f"not finite ({int(bad.sum()):,} of {n:,} samples; a degenerate surface has no normal there)")


@dataclass(frozen=True)
class Trajectory:
    """A tool trajectory sampled in time.

    Attributes
    ----------
    t_s : (n,) float - time stamps, strictly increasing, starting at 0 [s] (a planned corner is one sample).
    points_mm : (n, 3) float - tool contact points on the surface [mm].
    quats_wxyz : (n, 4) float - tool frame orientation, unit, hemisphere-continuous (w, x, y, z).
    feed_mm_s : (n,) float - path speed [mm/s].
    normals : (n, 3) float - outward unit surface normals at the points [-].
    s_mm : (n,) float - arc length along the path [mm].
    accel_mm_s2 : (n,) float - tangential acceleration [mm/s^2].
    segment : (n,) int - index of the toolpath segment (pass) each sample belongs to.
    meta : free information (pattern, limits used, ``tool``: the tool it was planned for...).
    """

    t_s: FloatArray
    points_mm: FloatArray
    quats_wxyz: FloatArray
    feed_mm_s: FloatArray
    normals: FloatArray
    s_mm: FloatArray
    accel_mm_s2: FloatArray
    segment: IntArray
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0]) if self.n else 0.0

    @property
    def length_mm(self) -> float:
        return float(self.s_mm[-1] - self.s_mm[0]) if self.n else 0.0

    def tool(self) -> "ToolSpec | None":
        """The tool the trajectory was planned for (``meta["tool"]``, as files carry it), or None if unknown."""
        from ..recipe import ToolSpec

        info = self.meta.get("tool")
        if not isinstance(info, dict) or info.get("diameter_mm") is None:
            return None
        names = {f.name for f in fields(ToolSpec)}
        return ToolSpec(**{k: v for k, v in info.items() if k in names and v is not None})

    def to_pandas(self):
        """The SPEC.md CSV columns (``t_s, x_mm, y_mm, z_mm, qw, qx, qy, qz, feed_mm_s, nx, ny, nz``) and more."""
        import pandas as pd

        p, q, nrm = self.points_mm, self.quats_wxyz, self.normals
        return pd.DataFrame({
            "t_s": self.t_s, "x_mm": p[:, 0], "y_mm": p[:, 1], "z_mm": p[:, 2],
            "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3],
            "feed_mm_s": self.feed_mm_s, "nx": nrm[:, 0], "ny": nrm[:, 1], "nz": nrm[:, 2],
            "s_mm": self.s_mm, "accel_mm_s2": self.accel_mm_s2, "segment": self.segment,
        })

    @staticmethod
    def from_arrays(t_s: Any, points_mm: Any, quats_wxyz: Any, feed_mm_s: Any, normals: Any,
                    s_mm: Any = None, accel_mm_s2: Any = None, segment: Any = None,
                    meta: dict[str, Any] | None = None) -> "Trajectory":
        t = np.asarray(t_s, float)
        p = np.asarray(points_mm, float)
        if s_mm is None:
            s_mm = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        if accel_mm_s2 is None:
            accel_mm_s2 = np.gradient(np.asarray(feed_mm_s, float), t) if len(t) > 1 else np.zeros_like(t)
        if segment is None:
            segment = np.zeros(len(t), dtype=np.int64)
        return Trajectory(t, p, np.asarray(quats_wxyz, float), np.asarray(feed_mm_s, float),
                          np.asarray(normals, float), np.asarray(s_mm, float), np.asarray(accel_mm_s2, float),
                          np.asarray(segment, dtype=np.int64), dict(meta or {}))
