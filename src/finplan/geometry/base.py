"""The one interface every workpiece surface answers.

A surface is sampled through parameters (u, v) in [0, 1]^2:

* parametric surfaces (NURBS/B-spline, analytic generators) evaluate
  ``Q(u, v)`` exactly;
* meshes map (u, v) linearly onto the xy box of their bounds and project
  that point onto the mesh along ``-z`` (ray casting); :meth:`MeshSurface.project`
  projects arbitrary points along any direction.

Normals are outward unit normals: for an open surface, the side the tool
approaches from (the side whose normal has a positive z component at the
middle of the surface, unless the file says otherwise).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._types import BoolArray, FloatArray, IntArray

#: largest coordinate a surface may have, |x|, |y|, |z| [mm] (1,000 km): far beyond any machine, and far
#: enough below the float range that squares, cross products and areas of the surface stay finite
MAX_COORD_MM = 1e9


@dataclass(frozen=True)
class SurfaceSample:
    """Points and normals at an array of parameters.

    Attributes
    ----------
    points_mm : (..., 3) float - points on the surface [mm].
    normals : (..., 3) float - outward unit normals [-].
    hit : (...) bool - False where a mesh ray missed (points/normals NaN there);
        all True for parametric surfaces.
    face : (...) int or None - index of the mesh triangle hit (-1 for a miss); None for
        parametric surfaces.
    """

    points_mm: FloatArray
    normals: FloatArray
    hit: BoolArray
    face: IntArray | None = None


class Surface(abc.ABC):
    """A workpiece surface (see the module docstring for the conventions)."""

    #: "nurbs", "bspline" or "mesh"
    kind: str = "surface"
    #: file or generator it came from
    source: str = ""

    @abc.abstractmethod
    def evaluate(self, u: Any, v: Any) -> SurfaceSample:
        """Points and outward unit normals at parameters ``u``, ``v`` (arrays of one shape, in [0, 1])."""

    def points(self, u: Any, v: Any) -> FloatArray:
        return self.evaluate(u, v).points_mm

    def normals(self, u: Any, v: Any) -> FloatArray:
        return self.evaluate(u, v).normals

    @property
    @abc.abstractmethod
    def bounds_mm(self) -> FloatArray:
        """(2, 3) float - axis-aligned bounding box [[xmin, ymin, zmin], [xmax, ymax, zmax]] [mm]."""

    @property
    @abc.abstractmethod
    def area_mm2(self) -> float:
        """Surface area [mm^2]."""

    @property
    def is_parametric(self) -> bool:
        return self.kind != "mesh"

    @abc.abstractmethod
    def info(self) -> dict[str, Any]:
        """What ``finplan surface info`` shows (JSON-able)."""

    def grid(self, nu: int, nv: int) -> SurfaceSample:
        """Evaluate on an ``nu`` x ``nv`` grid of parameters over [0, 1]^2 (arrays of shape (nu, nv, ...))."""
        u, v = np.meshgrid(np.linspace(0.0, 1.0, nu), np.linspace(0.0, 1.0, nv), indexing="ij")
        return self.evaluate(u, v)
