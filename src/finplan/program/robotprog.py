"""What the robot program writers share: the robot section, vendors, frames, blends, headers, numbers.

Frames (SPEC "Units and frames"; COMMON interfaces): a trajectory pose is the tool frame in the
workpiece frame (z = tool axis into the work).  ``robot.base`` is the robot base in the workpiece
frame, ``robot.tcp`` the tool tip in the flange frame.  KRL and RAPID program the poses in a work
object (``$BASE`` / ``wobjdata``) equal to the workpiece frame seen from the robot base,
``inv(T_base)``; URScript has no work object, so its poses are in the robot base frame,
``inv(T_base) @ T_tool``.  The TCP (``$TOOL``, ``tooldata``, ``set_tcp``) is ``robot.tcp``.

Vendors: a writer family belongs to one controller vendor (:data:`WRITER_VENDOR`); the recipe's
robot must be of that vendor (:func:`robot_vendor`: the arm model's ``vendor`` attribute when it has
one, else the model's name: ``ur*`` Universal Robots, ``kuka*`` / ``kr*`` KUKA, ``abb*`` / ``irb*``
ABB).

Blends: a target's blend (rounding) distance is at most :data:`BLEND_FRACTION` of each of its two
neighbouring moves (URScript ``movep``'s rule, used for all three), at most what keeps a circular
round-off within the plan's chord tolerance of the corner (``r tan(theta / 4) <= tol`` for a turn
``theta``), and zero where the plan stops; rounded down to the ladder :func:`blend_ladder_mm` so
that a program names few distinct values.
"""

from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InputError
from ..tolerances import TOL
from .gcode import sanitize_comment, stop_samples

if TYPE_CHECKING:  # pragma: no cover
    from ..recipe import Recipe
    from ..trajectory.model import Trajectory

__all__ = ["BLEND_FRACTION", "DIALECT_NAMES", "WRITER_VENDOR", "VENDOR_NAMES", "approach_retract_T",
           "blend_radii_mm", "blend_ladder_mm", "check_vendor", "force_control", "format_rows",
           "header_texts", "require_robot", "tcp_T", "robot_vendor", "tool_poses_T", "wrist_point_mm"]

#: a blend (rounding) distance is at most this fraction of each neighbouring move (URScript movep: 40 %)
BLEND_FRACTION = 0.4
#: writer family -> the controller vendor it writes for
WRITER_VENDOR = {"urscript": "ur", "krl": "kuka", "rapid": "abb"}
#: vendor key -> name in messages
VENDOR_NAMES = {"ur": "Universal Robots", "kuka": "KUKA", "abb": "ABB"}
#: writer family -> the language's name in messages
DIALECT_NAMES = {"urscript": "URScript", "krl": "KUKA KRL", "rapid": "ABB RAPID"}
#: blend ladder: 4 steps per octave from 1/64 mm, so a rounded-down value keeps >= 84 % of its bound
_LADDER_STEPS_PER_OCTAVE = 4
_LADDER_BOTTOM_MM = 1.0 / 64

_VENDOR_PATTERNS = (("ur", re.compile(r"^(ur\d|universal)", re.I)),
                    ("kuka", re.compile(r"^(kuka|kr\d|kr_|kr-)", re.I)),
                    ("abb", re.compile(r"^(abb|irb)", re.I)))


def robot_vendor(model: object, arm: Any = None) -> str | None:
    """The controller vendor of a robot model (``ur``, ``kuka``, ``abb``) or None when unknown.

    ``arm.vendor`` when the loaded model declares one; else from the model's name (``ur10``,
    ``kuka_kr6_r900``, ``kr6r900``, ``irb120``, ``abb_irb2400``) or the file stem of a ``.urdf``
    path, or the arm's own name.
    """
    declared = getattr(arm, "vendor", None) if arm is not None else None
    if declared:
        return str(declared).lower()
    names = []
    if model is not None:
        s = str(model)
        names.append(re.split(r"[\\/]", s)[-1].rsplit(".", 1)[0] if s.lower().endswith(".urdf") else s)
    if arm is not None and getattr(arm, "name", None):
        names.append(str(arm.name))
    for name in names:
        for vendor, pat in _VENDOR_PATTERNS:
            if pat.match(name.strip()):
                return vendor
    return None


def require_robot(recipe: "Recipe", dialect: str, robot: Any = None) -> Any:
    """The robot section a ``dialect`` program is written for: ``robot`` or ``recipe.robot``.

    Raises :class:`~finplan.errors.InputError` (exit 2) when there is none: without it the TCP and
    the work object are unknown.
    """
    robot = robot if robot is not None else getattr(recipe, "robot", None)
    if robot is None:
        raise InputError(f"{recipe.source}: a {DIALECT_NAMES[dialect]} program needs a robot: section "
                         f"(robot.model, robot.base, robot.tcp): without it the TCP and the work object "
                         f"are unknown; add one or write G-code (.ngc)")
    return robot


def check_vendor(recipe: "Recipe", dialect: str, robot: Any, arm: Any = None) -> str:
    """Refuse a program in a language the recipe's robot does not speak (InputError, exit 2)."""
    want = WRITER_VENDOR[dialect]
    model = getattr(robot, "model", None)
    got = robot_vendor(model, arm)
    if got is None:
        raise InputError(f"{recipe.source}: robot.model '{model}': cannot tell its controller vendor, so no "
                         f"{DIALECT_NAMES[dialect]} program is written (name the model ur*, kuka*/kr*, "
                         f"abb*/irb*, or give the arm model a vendor)")
    if got != want:
        other = {v: k for k, v in WRITER_VENDOR.items()}.get(got)
        ext = {"urscript": ".script", "krl": ".src", "rapid": ".mod"}.get(other or "", "")
        raise InputError(f"{recipe.source}: robot.model '{model}' is a {VENDOR_NAMES.get(got, got)} robot: it "
                         f"runs no {DIALECT_NAMES[dialect]} program"
                         + (f"; write {DIALECT_NAMES[other]} ({ext}) instead" if other else ""))
    return got


def force_control(recipe: "Recipe") -> float | None:
    """The force the program commands along the tool axis [N], or None for a position-only program.

    A recipe that sets ``process.force_n`` gets force control; the field's default (the
    simulator's 10 N) does not switch it on by itself.
    """
    proc = (recipe.raw or {}).get("process") if isinstance(getattr(recipe, "raw", None), dict) else None
    if isinstance(proc, dict) and proc.get("force_n") is not None:
        return float(recipe.process.force_n)
    return None


def tcp_T(robot: Any, recipe: "Recipe") -> np.ndarray:
    """(4, 4) flange -> tool tip [mm]: ``robot.tcp``, or without one ``tool.length_mm`` along the flange z."""
    try:
        return np.asarray(robot.tcp_T(float(recipe.tool.length_mm)), float)
    except TypeError:  # a robot section whose tcp_T takes no tool length
        return np.asarray(robot.tcp_T(), float)


def tool_poses_T(trajectory: "Trajectory") -> np.ndarray:
    """(n, 4, 4) the tool frame in the workpiece frame [mm] of every sample."""
    from .rotations import matrix_of_quats  # scipy's Rotation.from_quat(q).as_matrix(), the same bits

    q = np.asarray(trajectory.quats_wxyz, float)
    T = np.zeros((len(q), 4, 4))
    T[:, :3, :3] = matrix_of_quats(q[:, [1, 2, 3, 0]])  # scipy's order is (x, y, z, w)
    T[:, :3, 3] = np.asarray(trajectory.points_mm, float)
    T[:, 3, 3] = 1.0
    return T


def approach_retract_T(T: np.ndarray, lift_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """(4, 4) the approach pose over the first pose and the retract pose over the last one.

    Each is its pose moved ``lift_mm`` back along the tool axis (out of the work), same orientation.
    """
    a, r = T[0].copy(), T[-1].copy()
    a[:3, 3] -= lift_mm * a[:3, 2]
    r[:3, 3] -= lift_mm * r[:3, 2]
    return a, r


def blend_ladder_mm(r_mm: np.ndarray) -> np.ndarray:
    """``r_mm`` rounded down to the ladder 2^(k/4) / 64 mm (0 below its bottom)."""
    r = np.asarray(r_mm, float)
    out = np.zeros_like(r)
    ok = r >= _LADDER_BOTTOM_MM
    k = np.floor(np.log2(r[ok] / _LADDER_BOTTOM_MM) * _LADDER_STEPS_PER_OCTAVE + TOL.round_slack)
    out[ok] = _LADDER_BOTTOM_MM * np.exp2(k / _LADDER_STEPS_PER_OCTAVE)
    return np.minimum(out, r)


def blend_radii_mm(points_mm: np.ndarray, stop: np.ndarray, tol_mm: float,
                   fraction: float = BLEND_FRACTION) -> np.ndarray:
    """(n,) blend distance at each target [mm]: 0 at stops and at both ends.

    points_mm : (n, 3) float - the targets in order [mm].
    stop : (n,) bool - targets where the plan stops.
    tol_mm : the deviation a round-off may make from the corner [mm].
    """
    p = np.asarray(points_mm, float)
    n = len(p)
    r = np.zeros(n)
    if n < 3:
        return r
    d = np.diff(p, axis=0)
    L = np.linalg.norm(d, axis=1)
    u = d / np.maximum(L, np.finfo(float).tiny)[:, None]
    cos_t = np.clip(np.einsum("ij,ij->i", u[:-1], u[1:]), -1.0, 1.0)
    theta = np.arccos(cos_t)
    t4 = np.tan(np.minimum(theta, math.pi * 0.999) / 4)
    by_tol = np.where(t4 > 0, tol_mm / np.maximum(t4, np.finfo(float).tiny), np.inf)
    inner = np.minimum(fraction * np.minimum(L[:-1], L[1:]), by_tol)
    r[1:-1] = inner
    r[np.asarray(stop, bool)] = 0.0
    r[0] = r[-1] = 0.0
    return blend_ladder_mm(r)


def header_texts(trajectory: "Trajectory", recipe: "Recipe", dialect: str, n_targets: int,
                 extra: list[str] | None = None) -> list[str]:
    """The header facts every program carries (as the G-code's), sanitised: nothing can end a comment."""
    from .. import __version__

    robot = getattr(recipe, "robot", None)
    model = sanitize_comment(getattr(robot, "model", "?"))
    lines = [f"finplan program: {sanitize_comment(recipe.name)}",
             f"recipe {sanitize_comment(recipe.source)}",
             f"pattern {sanitize_comment(trajectory.meta.get('pattern', 'path'))}, {n_targets} targets, "
             f"{trajectory.length_mm:.3f} mm, {trajectory.duration_s:.3f} s planned",
             f"finplan {sanitize_comment(__version__)}, {DIALECT_NAMES[dialect]}, robot {model}"]
    for x in extra or []:  # finplan's own text: one line each (a newline is all that ends these comments)
        assert "\n" not in x and "\r" not in x
        lines.append(x)
    return lines


def format_rows(template: str, columns: np.ndarray, decimals: tuple[int, ...]) -> list[str]:
    """One string per row of ``columns`` (n, k) through a %-template, vectorised.

    Each column is rounded to its ``decimals`` first and a negative zero made positive, so no
    ``-0.000`` is written.
    """
    c = np.asarray(columns, float)
    if c.ndim == 1:
        c = c[:, None]
    r = np.empty_like(c)
    for j, d in enumerate(decimals):
        r[:, j] = np.round(c[:, j], d) + 0.0
    return [template % row for row in map(tuple, r.tolist())]


def stops(trajectory: "Trajectory", recipe: "Recipe") -> np.ndarray:
    """(n,) bool: the samples where the plan stops (as the G-code writer sees them)."""
    return stop_samples(trajectory, str(trajectory.meta.get("corner", recipe.motion.corner)))


def chord_tol_mm(trajectory: "Trajectory", recipe: "Recipe") -> float:
    return float(trajectory.meta.get("chord_tol_mm", recipe.path.chord_tol_mm))


def _axis_rows(arm: Any, q: np.ndarray, T0: np.ndarray, j: int) -> tuple[np.ndarray, np.ndarray]:
    """``(I - R) c = t`` rows of the line joint ``j`` turns about (base frame): any point c on it."""
    from ..robots.base import inv_T

    dq = np.zeros_like(q)
    dq[:, j] = math.pi / 2  # an exact quarter turn: well conditioned
    D = arm.fk(q + dq) @ inv_T(T0)
    return np.eye(3) - D[:, :3, :3], D[:, :3, 3]


def _wrist_point_screws(arm: Any, q: np.ndarray) -> np.ndarray:
    T0 = arm.fk(q)
    A = np.empty((len(q), 9, 3))
    b = np.empty((len(q), 9))
    for k, j in enumerate((3, 4, 5)):
        A[:, 3 * k:3 * k + 3], b[:, 3 * k:3 * k + 3] = _axis_rows(arm, q, T0, j)
    AtA = np.einsum("nki,nkj->nij", A, A)
    Atb = np.einsum("nki,nk->ni", A, b)
    return np.linalg.solve(AtA, Atb[..., None])[..., 0]


#: two configurations off every singularity where the wrist root point is found once per arm [rad]
_WRIST_REF_Q = np.array([[0.3, -0.6, 0.9, 0.4, 0.7, 0.2], [-1.1, 0.4, -0.5, -0.8, -1.2, 1.5]])


def wrist_point_mm(arm: Any, q_rad: np.ndarray) -> np.ndarray:
    """(n, 3) the wrist root point (where the wrist axes 4, 5, 6 meet) in the arm's base frame [mm].

    Found from the flange poses alone: a turn of one joint moves the flange about that joint's
    axis, whose points c satisfy ``(I - R) c = t``; the three wrist axes' equations together fix
    their common point (least squares), so any spherical-wrist model with an ``fk`` will do.  The
    point is fixed in the flange frame, so it is found there once per arm (at two reference
    configurations that must agree) and each pose costs one ``fk``; an arm whose wrist axes do not
    meet gets the least-squares point of every pose.
    """
    q = np.asarray(q_rad, float).reshape(-1, 6)
    c_f = getattr(arm, "_finplan_wrist_in_flange_mm", None)
    if c_f is None:
        from ..robots.base import inv_T

        w = _wrist_point_screws(arm, _WRIST_REF_Q)
        Tr = inv_T(arm.fk(_WRIST_REF_Q))
        local = np.einsum("nij,nj->ni", Tr[:, :3, :3], w) + Tr[:, :3, 3]
        scale = max(1.0, float(np.abs(local).max()))
        c_f = local[0] if np.abs(local[0] - local[1]).max() <= TOL.wrist_point_rel * scale else False
        try:
            object.__setattr__(arm, "_finplan_wrist_in_flange_mm", c_f)
        except (AttributeError, TypeError):
            pass
    if c_f is False:
        return _wrist_point_screws(arm, q)
    T = arm.fk(q)
    return np.einsum("nij,j->ni", T[:, :3, :3], c_f) + T[:, :3, 3]


def axis_point_mm(arm: Any, q_rad: np.ndarray, j: int) -> tuple[np.ndarray, np.ndarray]:
    """A point on joint ``j``'s axis [mm] and its unit direction, base frame, at one configuration."""
    q = np.asarray(q_rad, float).reshape(1, 6)
    A, t = _axis_rows(arm, q, arm.fk(q), j)
    c = np.linalg.lstsq(A[0], t[0], rcond=None)[0]  # the point of the line nearest the origin
    w, v = np.linalg.eigh(A[0].T @ A[0])
    return c, v[:, 0]


def check_line_budget(files: dict[str, str], line_budget: int, source: str, suffix: str = "") -> None:
    """Refuse a program file (of those ending in ``suffix``) longer than the controller's line budget."""
    for fname, text in files.items():
        if fname.endswith(suffix) and text.count("\n") > line_budget:
            raise InputError(f"{source}: {fname} has {text.count(chr(10))} lines, over the line budget {line_budget}")


def write_program_files(files: dict[str, str], path: Any, trajectory: "Trajectory", recipe: "Recipe",
                        what: str) -> list[Any]:
    """Write a program's files beside ``path`` after the limits gate; the written paths."""
    from pathlib import Path

    from ..fileio import write_text_atomic
    from ..limits import enforce_trajectory, lift_points_mm

    # the approach and retract poses (approach_retract_T) are no trajectory points: checked as well
    enforce_trajectory(trajectory, recipe, what=what,
                       extra_points_mm=lift_points_mm(trajectory, float(recipe.output.safe_height_mm)))
    p = Path(path)
    out = []
    for fname, text in files.items():
        target = p.with_name(fname)
        write_text_atomic(target, text)
        out.append(target)
    return out
