"""``plan(recipe) -> Plan``: surface, toolpath and trajectory, pure and deterministic."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    from .geometry.base import Surface
    from .recipe import Recipe
    from .toolpaths.model import Toolpath
    from .trajectory.model import Trajectory


@dataclass(frozen=True)
class Plan:
    """Everything planned for one recipe; backends act on it.

    recipe : the validated recipe.
    surface : the loaded workpiece surface.
    toolpath : the geometric path (:class:`finplan.toolpaths.Toolpath`).
    trajectory : the timed, oriented trajectory.
    """

    recipe: "Recipe"
    surface: "Surface"
    toolpath: "Toolpath"
    trajectory: "Trajectory"

    def summary(self) -> dict[str, Any]:
        """Pattern, points, length [mm], duration [s], moves and, for zigzag and Hilbert paths, the
        spread (max - min) / mean of the pass gaps or cell sides measured on the surface [-] (JSON-able)."""
        tr = self.trajectory
        out = {"name": self.recipe.name, "pattern": self.toolpath.pattern, "points": tr.n,
               "length_mm": round(tr.length_mm, 6), "duration_s": round(tr.duration_s, 6),
               "moves": self.toolpath.n_moves}
        if "spacing_spread" in self.toolpath.meta:
            out["spacing"] = self.toolpath.meta["spacing"]
            out["spacing_spread"] = self.toolpath.meta["spacing_spread"]
        return out


def plan(recipe: "Recipe") -> Plan:
    """Plan the recipe: load the surface, generate the pattern, time and orient it.

    Pure and deterministic: the same recipe gives the same arrays.  Machine limits are
    checked by :func:`finplan.limits.enforce_limits` where a program is written or a run
    dispatched, not here.
    """
    from .geometry import load_surface
    from .toolpaths import generate_toolpath
    from .trajectory.build import build_trajectory, motion_for
    from .trajectory.heap import populate_ahead

    # a one-shot command: a helper thread takes the page faults of the toolpath's arrays while the surface
    # loads and the path is laid out (finplan.trajectory.heap.populate_ahead; the trajectory's have their own)
    populate = populate_ahead(_toolpath_heap_bytes(recipe))
    try:
        surface = load_surface(recipe.surface) if recipe.surface is not None else None  # optional for a program path
        toolpath = generate_toolpath(surface, recipe.path, recipe.tool)
    finally:
        if populate is not None:
            populate.stop()
    if recipe.path.pattern == "program":  # timed by its F words, or re-planned (motion.replan)
        from .toolpaths.program import program_trajectory

        trajectory = program_trajectory(toolpath, recipe)
    else:
        trajectory = build_trajectory(toolpath, recipe.tool, motion_for(recipe), recipe.path)
    if getattr(recipe, "robot", None) is not None:  # slowed where the arm would move a joint too fast
        from .kinematics.reach import fit_to_robot

        trajectory = fit_to_robot(trajectory, recipe, surface)
    trajectory.meta["name"] = recipe.name
    return Plan(recipe, surface, toolpath, trajectory)


#: the heap a Hilbert toolpath's arrays take per cell while it is laid out and projected: the die STL's
#: order 9 faults in 9,700-10,600 pages of 4 KiB for its 262,144 cells (150-165 B a cell)
HEAP_BYTES_PER_CELL = 150


def _toolpath_heap_bytes(recipe: "Recipe") -> float:
    """About how much fresh heap the toolpath of ``recipe`` takes [bytes]: known before it is made for a
    Hilbert path (4^order cells), else 0 (no helper thread)."""
    path = recipe.path
    if path.pattern != "hilbert":
        return 0.0
    from .toolpaths.hilbert import MAX_ORDER
    try:
        order = int(path.order)
    except (TypeError, ValueError, OverflowError):  # a bad order is the toolpath's to refuse
        return 0.0
    return float(4 ** order) * HEAP_BYTES_PER_CELL if 1 <= order <= MAX_ORDER else 0.0
