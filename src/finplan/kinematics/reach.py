"""Can the recipe's robot follow the path?  The report of ``finplan path reach``.

:func:`reach_report` solves the whole path on the recipe's arm
(:func:`finplan.kinematics.joints.solve_path`) and measures what SPEC.md names:
the share of poses reachable, the first that is not and why, the minimum
manipulability, the peak joint speed over its limit on the planned timing,
the wrist flips, and the smallest clearance between the robot's links and the
part or a declared fixture box (``robot.fixtures_mm``).

Clearance model: each link is a capsule around its segment of the kinematic
skeleton (for a DH arm the ``d`` then ``a`` offsets between consecutive joint
frames; for other arms the segments between joint origins), with a radius from
:data:`LINK_RADII_MM` (the arm's housings, rounded up from its published
drawings) or :data:`DEFAULT_LINK_RADIUS_MM`.  The tool (flange to contact) is
not a link: it touches the part by design.  The part is its surface sampled
on a grid, the fixtures are boxes in the workpiece frame.  Clearance is
measured at up to :data:`CLEARANCE_POSES` poses spread evenly over the path
(all poses of a shorter path).

``search=True`` (``--search-spin``) tries the free rotation about the tool axis
(a constant offset, as a turned TCP frame: ``robot.tcp.rpy_deg``) and, when
``robot.base_search_mm`` gives a box, base positions in it, on an evenly
thinned copy of the path, then checks the best on the whole path and reports
the recipe settings that make it reachable (:class:`SearchResult`).
:func:`propose_base` places a robot for a part by the same search over a box
in front of the part.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from .._types import FloatArray
from ..errors import InputError
from ..tolerances import TOL
from .joints import JointPath, pose_matrices, rot_z, solve_path

try:  # the part's exact nearest-point query (optional; scipy's cKDTree answers the same without it)
    from .. import _fastgeom as _fg

    if not hasattr(_fg, "nearest_dist"):  # pragma: no cover - an extension built before it was added
        _fg = None
except ImportError:  # pragma: no cover - installed without a C compiler
    _fg = None

if TYPE_CHECKING:  # pragma: no cover
    from ..planning import Plan
    from ..robots.base import Arm
    from ..robots.spec import RobotSpec
    from ..trajectory.model import Trajectory

__all__ = ["ReachReport", "SearchResult", "reach_report", "search_reach", "propose_base", "link_capsules",
           "clearance_mm", "part_points_mm", "load_robot", "LINK_RADII_MM", "DEFAULT_LINK_RADIUS_MM",
           "CLEARANCE_POSES", "FIELDS", "pose_margin", "best_start_branch", "solve_recipe_path", "fit_to_robot", "check_robot", "sensible_base_mm", "fk_error", "tool_poses"]

#: capsule radius of each DH link segment (joints 1..6: the segment from frame i-1 to frame i) [mm];
#: the housings' radii rounded up (UR10: size 4 base/shoulder joints, 3 elbow, 2 wrists; UR5e smaller)
LINK_RADII_MM: dict[str, tuple[float, ...]] = {
    "ur10": (80.0, 65.0, 55.0, 48.0, 48.0, 48.0),
    "ur5e": (65.0, 55.0, 45.0, 38.0, 38.0, 38.0),
}
#: capsule radius of a link of an arm not in :data:`LINK_RADII_MM` [mm]
DEFAULT_LINK_RADIUS_MM = 50.0
#: most poses at which clearance is measured (spread evenly over the path)
CLEARANCE_POSES = 2000
#: capsule axis points further than this from the part's bounding box are measured to the box [mm]
NEAR_PART_MM = 250.0
#: points of the part's surface grid, per side
PART_GRID = 40
#: most poses of the thinned path a search evaluates each candidate on
SEARCH_POSES = 300
#: poses of the thinned path on which a search measures clearance
SEARCH_CLEARANCE_POSES = 100
#: constant spin offsets a search tries [deg]
SEARCH_SPIN_DEG = tuple(float(a) for a in range(0, 360, 15))
#: base positions per axis a base search tries (the box's corners, middle and quarter points)
SEARCH_BASE_STEPS = 5
#: a capsule's axis is sampled at most this fraction of its radius apart
_AXIS_STEP_REL = 0.5


# --- clearance ---------------------------------------------------------------------------------


def link_capsules(arm: "Arm", q_rad: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Capsules around the arm's links at (n, m) joint angles.

    Returns ``(segments, radii)``: (n, L, 2, 3) segment end points in the robot base frame [mm] and
    (L,) radii [mm].  A DH arm (``chain`` with ``d_mm``, ``frames``) gives two segments per link, along
    ``d`` (the previous frame's z) then along ``a``; a URDF arm its collision shapes as capsules
    (``capsule_segments``), or without any the segments between joint frame origins.  Segments shorter than ``TOL.length_mm`` are dropped.
    """
    q = np.asarray(q_rad, float)
    own = getattr(arm, "capsule_segments", None)  # a URDF arm's own collision shapes, as capsules
    if own is not None:
        segs, radii = own(q)
        if np.size(radii):
            return np.asarray(segs, float), np.asarray(radii, float)
    frames = getattr(arm, "frames", None)
    if frames is None:
        raise InputError(f"robot {getattr(arm, 'name', '?')}: no link geometry for a clearance check "
                         f"(the arm has no joint frames)")
    F = np.asarray(frames(q), float)  # (n, m+1, 4, 4)
    o = F[:, :, :3, 3]
    radii_table = LINK_RADII_MM.get(str(getattr(arm, "name", "")).lower())
    chain = getattr(arm, "chain", None)
    segs, radii = [], []
    for i in range(F.shape[1] - 1):
        r = radii_table[i] if radii_table is not None and i < len(radii_table) else DEFAULT_LINK_RADIUS_MM
        if chain is not None and hasattr(chain, "d_mm"):
            mid = o[:, i] + float(chain.d_mm[i]) * F[:, i, :3, 2]
            pieces = [(o[:, i], mid), (mid, o[:, i + 1])]
        else:
            pieces = [(o[:, i], o[:, i + 1])]
        for a, b in pieces:
            if np.max(np.linalg.norm(b - a, axis=1)) > TOL.length_mm:
                segs.append(np.stack([a, b], axis=1))
                radii.append(r)
    return np.stack(segs, axis=1), np.asarray(radii)


def _axis_samples(segments: FloatArray, radii: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Points along every capsule axis, at most ``_AXIS_STEP_REL * radius`` apart.

    Returns (n, P, 3) points [mm], (P,) the radius of each point's capsule [mm] and (P,) half the
    spacing of its samples [mm] (the most the axis strays from its nearest sample).
    """
    n, L = segments.shape[:2]
    length = np.max(np.linalg.norm(segments[:, :, 1] - segments[:, :, 0], axis=-1), axis=0)  # (L,)
    pts, rad, half = [], [], []
    for k in range(L):
        m = int(np.ceil(length[k] / (_AXIS_STEP_REL * radii[k]))) + 1
        s = np.linspace(0.0, 1.0, m)
        a, b = segments[:, k, 0], segments[:, k, 1]
        pts.append(a[:, None, :] + s[None, :, None] * (b - a)[:, None, :])
        rad.append(np.full(m, radii[k]))
        half.append(np.full(m, 0.5 * length[k] / max(m - 1, 1)))
    return np.concatenate(pts, axis=1), np.concatenate(rad), np.concatenate(half)


def _box_distance(p: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Signed distance of points (..., 3) to an axis-aligned box (negative inside) [mm]."""
    out = np.maximum(np.maximum(lo - p, p - hi), 0.0)
    outside = np.linalg.norm(out, axis=-1)
    inside = np.min(np.minimum(p - lo, hi - p), axis=-1)
    return np.where(inside > 0.0, -inside, outside)


def part_points_mm(plan: "Plan", n: int = PART_GRID) -> FloatArray | None:
    """(k, 3) points of the part's surface in the workpiece frame [mm] (a grid), or None without one."""
    surface = getattr(plan, "surface", None)
    if surface is None or plan.toolpath is not None and plan.toolpath.meta.get("projected", True) is False:
        return None
    try:
        g = surface.grid(n, n)
    except (AttributeError, NotImplementedError):  # pragma: no cover - surfaces without a grid
        return None
    p = np.asarray(g.points_mm, float).reshape(-1, 3)
    return p[np.all(np.isfinite(p), axis=1)]


_TREES: dict[bytes, Any] = {}

#: rows of a leaf of the part's k-d tree (:class:`_KdTree`)
KD_LEAF = 8


class _KdTree:
    """The part's points as a k-d tree for ``finplan._fastgeom.nearest_dist``: the points reordered so that
    node k (root 0, children 2k + 1, 2k + 2) covers rows [lo, hi), split at their middle row along the axis
    of their largest spread (``dims[k]``, -1 for a leaf of at most :data:`KD_LEAF` rows), with the box of its
    rows (``boxes[k]``: lowest x y z, highest x y z)."""

    def __init__(self, points: FloatArray) -> None:
        pts = np.array(points, dtype=float, order="C").reshape(-1, 3)
        m = len(pts)
        depth = max(int(np.ceil(np.log2(max(m, 1) / KD_LEAF))), 0) + 1
        size = 2 ** (depth + 1)
        self.dims = np.full(size, -1, dtype=np.int64)
        self.boxes = np.zeros((size, 6))
        self.boxes[:, :3], self.boxes[:, 3:] = np.inf, -np.inf  # an empty box: never nearer than the best
        stack = [(0, 0, m)]
        while stack:
            k, lo, hi = stack.pop()
            if k >= size or hi <= lo:
                continue
            seg = pts[lo:hi]
            self.boxes[k, :3], self.boxes[k, 3:] = seg.min(axis=0), seg.max(axis=0)
            if hi - lo <= KD_LEAF:
                continue
            dim = int(np.argmax(self.boxes[k, 3:] - self.boxes[k, :3]))
            pts[lo:hi] = seg[np.argsort(seg[:, dim], kind="stable")]
            mid = lo + (hi - lo) // 2
            self.dims[k] = dim
            stack += [(2 * k + 1, lo, mid), (2 * k + 2, mid, hi)]
        self.points = pts

    def nearest(self, q: FloatArray, bound: float) -> FloatArray:
        """(n,) distance from each of ``q`` (n, 3) to its nearest point, exact; inf where none is nearer than
        ``bound``."""
        q = np.ascontiguousarray(q, dtype=float).reshape(-1, 3)
        out = np.empty(len(q))
        _fg.nearest_dist(self.points, self.dims, self.boxes, KD_LEAF, q, float(bound), out)
        return out


def _tree(points: FloatArray) -> Any:
    """A k-d tree of the part's points, built once per point set (a search asks for it hundreds of times):
    :class:`_KdTree` where ``finplan._fastgeom`` is built (without scipy.spatial's import, 0.4-0.5 s of a
    robot command), else scipy's cKDTree; both answer the exact nearest distance, the same bits."""
    key = points.tobytes()
    if key not in _TREES:
        if len(_TREES) > 8:
            _TREES.clear()
        if _fg is not None:
            _TREES[key] = _KdTree(points)
        else:  # pragma: no cover - installed without a C compiler
            from scipy.spatial import cKDTree

            _TREES[key] = cKDTree(points, balanced_tree=False, compact_nodes=False)
    return _TREES[key]


def _nearest_mm(tree: Any, q: FloatArray, bound: float) -> FloatArray:
    """(n,) exact distance from each query to the tree's nearest point (inf where none is within ``bound``)."""
    if isinstance(tree, _KdTree):
        return tree.nearest(q, bound)
    dn, _ = tree.query(q, distance_upper_bound=bound)  # pragma: no cover - scipy's, without the extension
    return dn


def clearance_mm(arm: "Arm", q_rad: FloatArray, base_T: FloatArray, part_points: FloatArray | None = None,
                 fixtures_mm: Sequence[Any] = ()) -> FloatArray:
    """(n,) smallest distance between the arm's link capsules and the part points or fixture boxes [mm].

    The distances to the part's points are exact (the nearest point of a k-d tree, :func:`_nearest_mm`).
    Negative: a link enters a box, or a part point lies inside a capsule.  A conservative figure: the
    capsule axis is sampled, and the half-spacing of its samples is subtracted.  +inf with nothing
    to collide with.
    """
    q = np.asarray(q_rad, float)
    n = len(q)
    out = np.full(n, np.inf)
    if n == 0 or (part_points is None or not len(part_points)) and not fixtures_mm:
        return out
    segs, radii = link_capsules(arm, q)
    pts, rad, half = _axis_samples(segs, radii)
    B = np.asarray(base_T, float)
    pw = pts @ B[:3, :3].T + B[:3, 3]  # in the workpiece frame
    slack = rad + half
    if part_points is not None and len(part_points):
        pp = np.asarray(part_points, float)
        tree = _tree(pp)
        flat = pw.reshape(-1, 3)
        # far from the part the distance to its bounding box (a lower bound) is enough, and cheap:
        # a k-d tree query far from a flat cloud of points is slow
        d = _box_distance(flat, pp.min(axis=0), pp.max(axis=0))
        near = d < NEAR_PART_MM
        if near.any():
            d[near] = np.minimum(_nearest_mm(tree, flat[near], 2.0 * NEAR_PART_MM), 2.0 * NEAR_PART_MM)
        out = np.minimum(out, np.min(d.reshape(n, -1) - slack, axis=1))
    for box in fixtures_mm:
        lo, hi = (np.asarray(c, float) for c in box)
        d = _box_distance(pw, np.minimum(lo, hi), np.maximum(lo, hi))
        out = np.minimum(out, np.min(d - slack, axis=1))
    return out


# --- report ------------------------------------------------------------------------------------

#: the report's fields: key -> (unit, legend), in the order the text report prints them
FIELDS: dict[str, tuple[str, str]] = {
    "n_poses": ("", "poses on the path"),
    "reachable_frac": ("", "share of poses reachable"),
    "first_unreachable": ("", "first pose not reachable (path point, time, reason)"),
    "min_manipulability": ("mm^3", "smallest manipulability sqrt(det(J J^T))"),
    "min_wrist_margin": ("", "smallest |sin q5| (wrist singularity at 0)"),
    "peak_joint_speed_frac": ("", "largest joint speed over its limit, as planned"),
    "peak_joint_accel_frac": ("", "largest joint acceleration over its limit, as planned"),
    "wrist_flips": ("", "wrist flips (sign changes of q5)"),
    "branch_changes": ("", "changes of IK branch (any kind)"),
    "min_clearance_mm": ("mm", "smallest clearance between the links and the part or fixtures"),
    "duration_s": ("s", "path duration as planned"),
    "robot_duration_s": ("s", "path duration slowed where a joint was too fast"),
}


@dataclass(frozen=True)
class SearchResult:
    """What a spin / base search found.

    spin_offset_deg : constant rotation about the tool axis [deg]; base_xyz_mm : the base position [mm].
    reachable : the whole path is reachable with them (checked on every pose).
    settings : recipe overrides that apply it (``--set`` values).
    tried : candidates evaluated; margin : the winner's smallest margin [-].
    """

    spin_offset_deg: float
    base_xyz_mm: tuple[float, float, float]
    reachable: bool
    reachable_frac: float
    wrist_flips: int
    margin: float
    tried: int
    settings: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"spin_offset_deg": self.spin_offset_deg, "base_xyz_mm": list(self.base_xyz_mm),
                "reachable": self.reachable, "reachable_frac": self.reachable_frac,
                "wrist_flips": self.wrist_flips, "margin": self.margin, "tried": self.tried,
                "settings": list(self.settings)}


@dataclass(frozen=True)
class ReachReport:
    """The reach check of a path on a robot (SPEC.md ``path reach --format json`` keys, and more).

    ``joints`` is the joint trajectory (:class:`~finplan.kinematics.joints.JointPath`);
    ``clearance`` the per-pose clearance [mm] (NaN where not measured, None without a collision
    model); ``search`` what ``--search-spin`` found, or None.
    """

    robot: str
    n_poses: int
    reachable_frac: float
    first_unreachable: dict[str, Any] | None
    min_manipulability: float | None
    min_wrist_margin: float | None
    peak_joint_speed_frac: float
    peak_joint_accel_frac: float | None
    wrist_flips: int
    branch_changes: tuple[dict[str, Any], ...]
    min_clearance_mm: float | None
    clearance_at: int | None
    duration_s: float
    robot_duration_s: float
    reasons: dict[str, int]
    base_xyz_mm: tuple[float, ...]
    base_rpy_deg: tuple[float, ...]
    spin_offset_deg: float
    joints: JointPath = field(repr=False, compare=False)
    clearance: FloatArray | None = field(default=None, repr=False, compare=False)
    search: SearchResult | None = None

    @property
    def ok(self) -> bool:
        """Every pose reachable."""
        return self.n_poses > 0 and self.first_unreachable is None

    def to_dict(self) -> dict[str, Any]:
        return {"robot": self.robot, "n_poses": self.n_poses, "reachable_frac": self.reachable_frac,
                "first_unreachable": self.first_unreachable, "min_manipulability": self.min_manipulability,
                "min_wrist_margin": self.min_wrist_margin, "peak_joint_speed_frac": self.peak_joint_speed_frac,
                "peak_joint_accel_frac": self.peak_joint_accel_frac, "wrist_flips": self.wrist_flips,
                "branch_changes": [dict(c) for c in self.branch_changes],
                "min_clearance_mm": self.min_clearance_mm, "clearance_at": self.clearance_at,
                "duration_s": self.duration_s, "robot_duration_s": self.robot_duration_s,
                "reasons": dict(self.reasons), "base_xyz_mm": list(self.base_xyz_mm),
                "base_rpy_deg": list(self.base_rpy_deg), "spin_offset_deg": self.spin_offset_deg,
                "search": None if self.search is None else self.search.to_dict()}

    def rows(self) -> list[tuple[str, Any, str, str]]:
        """(key, value, unit, legend) of :data:`FIELDS`, for a text report."""
        d = self.to_dict()
        d["branch_changes"] = len(self.branch_changes)
        fu = self.first_unreachable
        d["first_unreachable"] = (None if fu is None
                                  else f"point {fu['index']}, t {fu['t_s']:.6g} s: {fu['reason']}")
        return [(k, d[k], unit, legend) for k, (unit, legend) in FIELDS.items()]


def load_robot(recipe: Any) -> tuple["Arm", "RobotSpec"]:
    """The arm and ``robot:`` section of a recipe; InputError (exit 2) when it has none."""
    robot = getattr(recipe, "robot", None)
    if robot is None:
        raise InputError(f"{getattr(recipe, 'source', '') or 'recipe'}: no robot: section "
                         f"(add robot: {{model: ur10, base: {{xyz_mm: [...]}}}})")
    from pathlib import Path

    from ..robots import load_arm

    source = getattr(recipe, "source", "") or ""
    return load_arm(robot, Path(source).parent if source else "."), robot


def _tcp_T(robot: "RobotSpec", recipe: Any) -> FloatArray:
    tool = getattr(recipe, "tool", None)
    return np.asarray(robot.tcp_T(float(getattr(tool, "length_mm", 0.0) or 0.0)), float)


def _finite_min(a: Any) -> float | None:
    a = np.asarray(a, float)
    a = a[np.isfinite(a)]
    return float(a.min()) if a.size else None


def _clearance(arm: "Arm", jp: JointPath, base_T: FloatArray, part: FloatArray | None,
               fixtures: Sequence[Any]) -> FloatArray | None:
    """(n,) clearance at evenly spread poses (NaN elsewhere) or None without anything to collide with."""
    if (part is None or not len(part)) and not fixtures:
        return None
    if not hasattr(arm, "frames"):
        return None
    n = jp.n
    ok = np.all(np.isfinite(jp.q_rad), axis=1)
    idx = np.flatnonzero(ok)
    if len(idx) > CLEARANCE_POSES:
        idx = idx[np.unique(np.round(np.linspace(0, len(idx) - 1, CLEARANCE_POSES)).astype(np.int64))]
    out = np.full(n, np.nan)
    if len(idx):
        out[idx] = clearance_mm(arm, jp.q_rad[idx], base_T, part, fixtures)
    return out


#: poses of the thinned path on which the start branches are compared for clearance
BRANCH_POSES = 200


def best_start_branch(arm: "Arm", robot: "RobotSpec", tr: "Trajectory", base_T: FloatArray, tcp_T: FloatArray,
                      spin_offset_rad: float, part: FloatArray | None, fixtures: Sequence[Any]) -> int | None:
    """The closed-form start branch that reaches most of the path clear of the part and the fixtures.

    Every branch is solved on an evenly thinned copy of the path (:data:`BRANCH_POSES`) and scored:
    share reachable, then clearance >= 0, then no wrist flip, fewest branch changes, widest margin,
    then the largest clearance.  None for a numerical solver or without anything to collide with
    (:func:`~finplan.kinematics.joints.solve_path` then chooses by margin alone).
    """
    if (part is None or not len(part)) and not fixtures or not hasattr(arm, "frames") or tr.n == 0:
        return None
    thin = _thinned(tr, BRANCH_POSES)
    from .joints import flange_targets

    F0 = flange_targets(pose_matrices(thin.points_mm[:1], thin.quats_wxyz[:1]), base_T, tcp_T, spin_offset_rad)
    k = np.asarray(arm.ik(F0, None)).shape[1]
    if k < 2:
        return None
    best: tuple[Any, ...] | None = None
    for b in range(k):
        jp = solve_path(arm, robot, thin, spin_offset_rad=spin_offset_rad, base_T=base_T, tcp_T=tcp_T,
                        start_branch=b)
        ok = np.all(np.isfinite(jp.q_rad), axis=1)
        cl = clearance_mm(arm, jp.q_rad[ok], base_T, part, fixtures) if ok.any() else np.array([-np.inf])
        c = float(np.min(cl)) if len(cl) else -np.inf
        frac, flips, changes, margin = _score(jp)
        score = (frac, c >= 0.0, flips, changes, margin if c >= 0.0 else c, c)
        if best is None or score > best[0]:
            best = (score, b)
    return None if best is None else int(best[1])


def reach_report(plan: "Plan", arm: "Arm | None" = None, robot: "RobotSpec | None" = None, *,
                 search: bool = False, retime: bool = True, spin_offset_deg: float = 0.0,
                 clearance: bool = True) -> ReachReport:
    """Solve the plan's path on its recipe's robot and report what SPEC.md names.

    plan : the planned recipe (its ``robot:`` section, unless ``arm`` and ``robot`` are given).
    search : also search the spin offset and (with ``robot.base_search_mm``) the base position
        (:func:`search_reach`); the report is then that of the best candidate found.
    retime : slow the path where a joint is too fast (else such poses are unreachable).
    clearance : measure clearance to the part (and ``robot.fixtures_mm`` boxes).
    """
    if arm is None or robot is None:
        a2, r2 = load_robot(plan.recipe)
        arm, robot = arm or a2, robot or r2
    found = None
    if search:
        found = search_reach(plan, arm, robot)
        spin_offset_deg = found.spin_offset_deg
        robot = replace(robot, base=replace(robot.base, xyz_mm=found.base_xyz_mm))
    base_T = np.asarray(robot.base_T(), float)
    tcp_T = _tcp_T(robot, plan.recipe)
    tr = plan.trajectory
    fixtures = tuple(getattr(robot, "fixtures_mm", None) or ()) if clearance else ()
    part = part_points_mm(plan) if clearance else None
    spin = float(np.radians(spin_offset_deg))
    b0 = best_start_branch(arm, robot, tr, base_T, tcp_T, spin, part, fixtures)
    jp = solve_path(arm, robot, tr, spin_offset_rad=spin, retime=retime, base_T=base_T, tcp_T=tcp_T,
                    start_branch=b0)
    cl = _clearance(arm, jp, base_T, part, fixtures)
    if cl is not None:
        hit = np.isfinite(cl) & (cl < 0.0) & jp.reachable
        if hit.any():
            reason = jp.reason.copy()
            reason[hit] = "collision"
            jp = replace(jp, reason=reason, reachable=reason == "")
    n = jp.n
    min_cl = _finite_min(cl) if cl is not None else None
    cl_at = int(np.nanargmin(cl)) if min_cl is not None else None
    accel = jp.peak_joint_accel_frac
    return ReachReport(
        robot=jp.arm, n_poses=n, reachable_frac=float(jp.reachable.mean()) if n else 0.0,
        first_unreachable=jp.first_unreachable(), min_manipulability=_finite_min(jp.manipulability),
        min_wrist_margin=_finite_min(jp.wrist_margin), peak_joint_speed_frac=float(jp.peak_joint_speed_frac),
        peak_joint_accel_frac=None if not np.isfinite(accel) else float(accel), wrist_flips=jp.wrist_flips,
        branch_changes=tuple(c.to_dict() for c in jp.changes), min_clearance_mm=min_cl, clearance_at=cl_at,
        duration_s=float(tr.duration_s), robot_duration_s=jp.duration_s, reasons=jp.reason_counts(),
        base_xyz_mm=tuple(float(v) for v in robot.base.xyz_mm),
        base_rpy_deg=tuple(float(v) for v in robot.base.rpy_deg), spin_offset_deg=float(spin_offset_deg),
        joints=jp, clearance=cl, search=found)


def solve_recipe_path(recipe: Any, trajectory: "Trajectory", surface: Any = None, *,
                      retime: bool = False) -> tuple[JointPath, "Arm", "RobotSpec"]:
    """The joint path of a recipe's robot along ``trajectory`` (the one choice of start branch that
    :func:`reach_report`, the planner's slow-down and the limits gate share).

    surface : the part, for the start branch clear of it (default: none; fixtures still count).
    """
    from types import SimpleNamespace

    arm, robot = load_robot(recipe)
    base_T = np.asarray(robot.base_T(), float)
    tcp_T = _tcp_T(robot, recipe)
    fixtures = tuple(getattr(robot, "fixtures_mm", None) or ())
    part = part_points_mm(SimpleNamespace(surface=surface, toolpath=None)) if surface is not None else None  # type: ignore[arg-type]
    b0 = best_start_branch(arm, robot, trajectory, base_T, tcp_T, 0.0, part, fixtures)
    jp = solve_path(arm, robot, trajectory, retime=retime, base_T=base_T, tcp_T=tcp_T, start_branch=b0)
    return jp, arm, robot


def fit_to_robot(trajectory: "Trajectory", recipe: Any, surface: Any = None) -> "Trajectory":
    """``trajectory`` slowed where the recipe's robot would move a joint faster than its speed or
    acceleration limit (the same samples, re-stamped; see
    :func:`~finplan.kinematics.joints.retime_steps`); unchanged without a ``robot:`` section."""
    if getattr(recipe, "robot", None) is None or trajectory.n < 2:
        return trajectory
    from .joints import retimed_trajectory

    jp, _, _ = solve_recipe_path(recipe, trajectory, surface, retime=True)
    return retimed_trajectory(trajectory, jp.t_s)


def check_robot(trajectory: "Trajectory", recipe: Any, surface: Any = None) -> list[Any]:
    """The limits gate on the recipe's robot (:mod:`finplan.limits`): one
    :class:`~finplan.limits.LimitViolation` per breached limit, at its worst path point.

    Reach (poses out of reach, at a singularity: the first such point), each joint's position
    against ``robot.joint_min_deg`` / ``joint_max_deg``, speed against ``max_joint_speed_deg_s`` and
    acceleration against ``max_joint_accel_deg_s2`` (in degrees; the model's limits when the recipe
    gives none), and clearance between the links and the part or ``robot.fixtures_mm`` (below 0 mm).
    The trajectory is checked as it is timed (``plan`` has already slowed it where a joint is too
    fast).  ``surface`` defaults to the recipe's (loaded here).
    """
    from types import SimpleNamespace

    from ..errors import FinplanError
    from ..limits import LimitViolation, exceeds

    if getattr(recipe, "robot", None) is None or trajectory.n == 0:
        return []
    if surface is None:
        try:
            from ..geometry import load_surface

            surface = load_surface(recipe.surface)
        except (FinplanError, OSError):  # pragma: no cover - the plan loaded it already
            surface = None
    jp, arm, robot = solve_recipe_path(recipe, trajectory, surface, retime=False)
    t = jp.t_s
    p = np.asarray(trajectory.points_mm, float)
    out: list[Any] = []

    def at(i: int) -> dict[str, Any]:
        return {"index": int(i), "point_mm": tuple(float(c) for c in p[i]), "t_s": float(t[i])}

    for reason in ("out of reach", "singularity"):
        bad = np.flatnonzero(jp.reason == reason)
        if bad.size:
            text = (f"{'pose out of reach' if reason == 'out of reach' else 'pose at a singularity'} of "
                    f"{jp.arm} placed at robot.base")
            out.append(LimitViolation("reach" if reason == "out of reach" else "singularity", float(bad.size), 0.0,
                                      "", "robot.base", count=int(bad.size), text=text, **at(int(bad[0]))))
    q_deg = np.degrees(jp.q_rad)
    lo, hi = np.degrees(jp.joint_min_rad), np.degrees(jp.joint_max_rad)
    v_deg = np.degrees(np.abs(jp.joint_speed_rad_s))
    a_deg = np.degrees(np.abs(jp.joint_accel_rad_s2))
    vmax = np.degrees(jp.max_joint_speed_rad_s)
    amax = getattr(arm, "max_joint_accel_rad_s2", None)
    amax = None if amax is None else np.degrees(np.asarray(amax, float))
    with np.errstate(invalid="ignore"):
        for j in range(jp.n_joints):
            name = f"joint {j + 1}"
            qj = np.where(np.isfinite(q_deg[:, j]), q_deg[:, j], np.nan)
            above = qj > hi[j] + np.degrees(TOL.angle_rad)
            if above.any():
                i = int(np.nanargmax(np.where(above, qj, np.nan)))
                out.append(LimitViolation(name, float(qj[i]), float(hi[j]), "deg", f"robot.joint_max_deg[{j + 1}]",
                                          count=int(above.sum()), **at(i)))
            below = qj < lo[j] - np.degrees(TOL.angle_rad)
            if below.any():
                i = int(np.nanargmin(np.where(below, qj, np.nan)))
                out.append(LimitViolation(name, float(qj[i]), float(lo[j]), "deg", f"robot.joint_min_deg[{j + 1}]",
                                          count=int(below.sum()), **at(i)))
            for what, val, lim, key, unit in (("speed", v_deg[:, j], vmax[j], "max_joint_speed_deg_s", "deg/s"),
                                              ("accel", a_deg[:, j], None if amax is None else amax[j],
                                               "max_joint_accel_deg_s2", "deg/s^2")):
                if lim is None:
                    continue
                bad = exceeds(np.where(np.isfinite(val), val, 0.0), lim)
                if bad.any():
                    i = int(np.argmax(np.where(bad, val, -np.inf)))
                    out.append(LimitViolation(f"{name} {what}", float(val[i]), float(lim), unit,
                                              f"robot.{key}[{j + 1}]", count=int(bad.sum()), **at(i)))
    fixtures = tuple(getattr(robot, "fixtures_mm", None) or ())
    part = part_points_mm(SimpleNamespace(surface=surface, toolpath=None)) if surface is not None else None  # type: ignore[arg-type]
    cl = _clearance(arm, jp, np.asarray(robot.base_T(), float), part, fixtures)
    if cl is not None:
        hit = np.isfinite(cl) & (cl < 0.0)
        if hit.any():
            i = int(np.nanargmin(cl))
            out.append(LimitViolation("clearance", float(cl[i]), 0.0, "mm",
                                      "zero clearance (robot links vs the part and robot.fixtures_mm)",
                                      count=int(hit.sum()), **at(i)))
    return out


# --- search ------------------------------------------------------------------------------------


def _thinned(tr: "Trajectory", most: int) -> "Trajectory":
    if tr.n <= most:
        return tr
    from ..trajectory.model import Trajectory

    idx = np.unique(np.round(np.linspace(0, tr.n - 1, most)).astype(np.int64))
    return Trajectory.from_arrays(tr.t_s[idx], tr.points_mm[idx], tr.quats_wxyz[idx], tr.feed_mm_s[idx],
                                  tr.normals[idx], tr.s_mm[idx], tr.accel_mm_s2[idx], tr.segment[idx],
                                  dict(tr.meta))


def _margin(jp: JointPath) -> float:
    """Smallest margin along a joint path: wrist |sin q5| and joint-limit distance over pi [-]."""
    ok = np.all(np.isfinite(jp.q_rad), axis=1)
    if not ok.any():
        return 0.0
    q = jp.q_rad[ok]
    lim = np.minimum(q - jp.joint_min_rad, jp.joint_max_rad - q).min(axis=1) / np.pi
    m = float(np.clip(lim, 0.0, 1.0).min())
    w = jp.wrist_margin[ok]
    if np.isfinite(w).any():
        m = min(m, float(np.nanmin(w)))
    return m


#: a clearance this large counts as a full margin in :func:`pose_margin` [mm]
FULL_CLEARANCE_MM = 100.0


def pose_margin(report: "ReachReport") -> FloatArray:
    """(n,) each pose's margin in [0, 1]: the least of the wrist margin |sin q5|, the nearest joint limit's
    distance over pi, and the clearance over :data:`FULL_CLEARANCE_MM` (where measured); 0 where
    the pose is not reachable [-]."""
    jp = report.joints
    q = jp.q_rad
    with np.errstate(invalid="ignore"):
        lim = np.clip(np.minimum(q - jp.joint_min_rad, jp.joint_max_rad - q).min(axis=1) / np.pi, 0.0, 1.0)
        m = lim.copy()
        w = jp.wrist_margin
        m = np.where(np.isfinite(w), np.minimum(m, w), m)
        if report.clearance is not None:
            c = np.clip(report.clearance / FULL_CLEARANCE_MM, 0.0, 1.0)
            m = np.where(np.isfinite(c), np.minimum(m, c), m)
    return np.where(jp.reachable & np.isfinite(m), m, 0.0)


def _score(jp: JointPath) -> tuple[float, int, int, float]:
    return (float(jp.reachable.mean()) if jp.n else 0.0, -jp.wrist_flips, -len(jp.changes), _margin(jp))


def _grid(box: Any, steps: int) -> FloatArray:
    lo, hi = (np.asarray(c, float) for c in box)
    axes = [np.linspace(a, b, steps) if b - a > TOL.length_mm else np.array([a]) for a, b in zip(lo, hi)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    # from the box's centre outwards: on equal scores the most central candidate wins
    c = 0.5 * (lo + hi)
    return g[np.lexsort((np.arange(len(g)), np.linalg.norm(g - c, axis=1)))]


def search_reach(plan: "Plan", arm: "Arm", robot: "RobotSpec", *, spins_deg: Sequence[float] = SEARCH_SPIN_DEG,
                 base_box_mm: Any = None, steps: int = SEARCH_BASE_STEPS) -> SearchResult:
    """The spin offset (and base position, given a box) that best reaches the path.

    Candidates are scored on an evenly thinned copy of the path (:data:`SEARCH_POSES`): the share
    reachable, then no wrist flips, then fewest branch changes, then the widest margin (wrist
    ``|sin q5|``, joint-limit distance); the best is then solved on the whole path.  ``base_box_mm``
    (default ``robot.base_search_mm``) is [[x0, y0, z0], [x1, y1, z1]] in the workpiece frame [mm];
    without it the base stays where the recipe puts it.  Deterministic.
    """
    tr = plan.trajectory
    thin = _thinned(tr, SEARCH_POSES)
    tcp_T = _tcp_T(robot, plan.recipe)
    box = base_box_mm if base_box_mm is not None else getattr(robot, "base_search_mm", None)
    bases = _grid(box, steps) if box is not None else np.asarray([robot.base.xyz_mm], float)
    B0 = np.asarray(robot.base_T(), float)
    fixtures = tuple(getattr(robot, "fixtures_mm", None) or ())
    part = part_points_mm(plan)
    few = thin if thin.n <= SEARCH_CLEARANCE_POSES else _thinned(thin, SEARCH_CLEARANCE_POSES)
    scored: dict[tuple[int, float], tuple[Any, ...]] = {}

    def score(k: int, spin: float) -> tuple[Any, ...]:
        if (k, spin) not in scored:
            B = B0.copy()
            B[:3, 3] = bases[k]
            jp = solve_path(arm, robot, thin, spin_offset_rad=float(np.radians(spin)), base_T=B, tcp_T=tcp_T)
            frac, flips, changes, margin = _score(jp)
            c = np.inf
            if hasattr(arm, "frames") and (part is not None or fixtures):
                idx = np.searchsorted(thin.t_s, few.t_s)
                q = jp.q_rad[np.clip(idx, 0, jp.n - 1)]
                q = q[np.all(np.isfinite(q), axis=1)]
                c = float(np.min(clearance_mm(arm, q, B, part, fixtures))) if len(q) else -np.inf
            scored[(k, spin)] = (frac, c >= 0.0, flips, changes, margin if c >= 0.0 else min(c, 0.0), -k)
        return scored[(k, spin)]

    # coarse: every base at the quarter turns; fine: every spin at the three best bases
    coarse = [a for a in spins_deg if float(a) % 90.0 == 0.0] or list(spins_deg)[:1]
    ranked = sorted(range(len(bases)), key=lambda k: max(score(k, float(a)) for a in coarse), reverse=True)
    cands = [(score(k, float(a)), float(a), k) for k in ranked[:3] for a in spins_deg]
    tried = len(scored)
    _, spin, kbest = max(cands, key=lambda c: (c[0], -c[1]))
    xyz = tuple(float(v) for v in bases[kbest])
    B = B0.copy()
    B[:3, 3] = xyz
    full = solve_path(arm, robot, tr, spin_offset_rad=float(np.radians(spin)), base_T=B, tcp_T=tcp_T)
    settings = []
    if spin != 0.0:
        from ..robots.base import matrix_rpy

        R = (tcp_T @ rot_z(-np.radians(spin)))[:3, :3]
        rpy = np.round(np.degrees(matrix_rpy(R)), 6) + 0.0
        xyz_tcp = np.round(tcp_T[:3, 3], 6) + 0.0
        settings.append(f"robot.tcp={{xyz_mm: [{', '.join(f'{v:g}' for v in xyz_tcp)}], "
                        f"rpy_deg: [{', '.join(f'{v:g}' for v in rpy)}]}}")
    if box is not None:
        settings.append(f"robot.base.xyz_mm=[{', '.join(f'{v:g}' for v in np.round(xyz, 3) + 0.0)}]")
    return SearchResult(spin, xyz, full.ok, float(full.reachable.mean()) if full.n else 0.0, full.wrist_flips,
                        _margin(full), tried, tuple(settings))


def sensible_base_mm(plan: "Plan", reach_mm: float) -> tuple[float, float, float]:
    """A base position for an arm of reach ``reach_mm`` working a part from above, without a search [mm].

    On the part's -x side, half the reach from the part's near edge, level with the part's middle
    in y, 10 % of the reach below the part's top: the tool reaches down with the elbow up.
    ``propose_base`` refines it by a search.
    """
    from ..plots.path import part_bounds_mm

    lo, hi = part_bounds_mm(plan)
    c = 0.5 * (lo + hi)
    return (float(lo[0] - 0.5 * reach_mm), float(c[1]), float(hi[2] - 0.1 * reach_mm))


def propose_base(plan: "Plan", arm: "Arm", robot: "RobotSpec", *, reach_mm: float | None = None) -> SearchResult:
    """A base position for a part: the best of a box of positions beside the part (:func:`search_reach`).

    The box lies on the part's -x side, from 35 % to 65 % of the arm's reach away from the part's
    centre horizontally, from the part's top down by 30 % of the reach (the tool works from above);
    the base keeps the recipe's orientation.  ``reach_mm`` defaults to the flange's distance at zero
    joints.
    """
    from ..plots.path import part_bounds_mm
    from .joints import characteristic_length_mm

    R = float(reach_mm if reach_mm is not None else characteristic_length_mm(arm))
    lo, hi = part_bounds_mm(plan)
    c = 0.5 * (lo + hi)
    half_x = 0.5 * float(hi[0] - lo[0])
    box = [[c[0] - half_x - 0.65 * R, c[1], float(hi[2]) - 0.3 * R],
           [c[0] - half_x - 0.35 * R, c[1], float(hi[2])]]
    return search_reach(plan, arm, robot, base_box_mm=box)


def tool_poses(tr: "Trajectory") -> FloatArray:
    """(n, 4, 4) tool frames of a trajectory in the workpiece frame [mm]."""
    return pose_matrices(tr.points_mm, tr.quats_wxyz)


def fk_error(arm: "Arm", robot: "RobotSpec", tr: "Trajectory", jp: JointPath, tcp_T: Any = None,
             fk: Any = None) -> tuple[float, float]:
    """Largest position [mm] and angle [deg] error between ``T_base @ fk(q) @ T_tcp`` and the path's tool frames.

    fk : an independent forward kinematics ((n, m) -> (n, 4, 4) flange in base) in place of the arm's own.
    """
    C = np.asarray(tcp_T if tcp_T is not None else robot.tcp_T(), float)
    T = np.asarray(robot.base_T(), float) @ np.asarray((fk or arm.fk)(jp.q_rad), float) @ C
    T = T @ rot_z(-jp.spin_offset_rad)
    P = tool_poses(tr)
    dp = float(np.max(np.linalg.norm(T[:, :3, 3] - P[:, :3, 3], axis=1)))
    Rrel = np.einsum("nji,njk->nik", P[:, :3, :3], T[:, :3, :3])
    cos = np.clip((np.trace(Rrel, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    # the angle from the antisymmetric part too, accurate near 0 where acos is not
    s = 0.5 * np.linalg.norm(np.stack([Rrel[:, 2, 1] - Rrel[:, 1, 2], Rrel[:, 0, 2] - Rrel[:, 2, 0],
                                       Rrel[:, 1, 0] - Rrel[:, 0, 1]], axis=1), axis=1)
    ang = np.degrees(np.arctan2(s, cos))
    return dp, float(np.max(ang))


