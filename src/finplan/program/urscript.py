"""URScript (Universal Robots) from a trajectory: one ``def name(): ... end`` program.

* Poses ``p[x, y, z, rx, ry, rz]``: metres, and a rotation vector in radians from scipy's
  ``Rotation.as_rotvec`` (right at 180 degrees, where tool-down poses sit; the textbook
  ``acos((trace - 1) / 2)`` form is not), in the robot base frame (URScript has no work object:
  ``inv(robot.base) @ pose``).  ``set_tcp`` is ``robot.tcp``; ``set_payload`` the process payload.
* Motion: ``movej`` to the approach pose (``output.safe_height_mm`` back along the tool axis
  from the first pose; with a joint solution, ``get_inverse_kin`` near its first configuration, so
  the arm starts on the planned branch), ``movel`` down to the first pose at
  ``output.plunge_feed_mm_s``, one ``movep`` per trajectory sample at the cruise feed (constant tool
  speed, m/s) and ``motion.accel_mm_s2`` (m/s^2) with blend radius ``r`` (m) at most 40 % of either
  neighbouring move and zero where the plan stops (:func:`~finplan.program.robotprog.blend_radii_mm`),
  ``movel`` back out to the retract pose.
* Force (a recipe that sets ``process.force_n``): after the approach (at rest, off the part)
  ``zero_ftsensor()``; after the plunge ``force_mode`` with the task frame at the pose, compliant
  along z only (selection ``[0, 0, 1, 0, 0, 0]``), wrench ``[0, 0, F, 0, 0, 0]`` (tool z points into
  the work), type 2 (frame as given), limits: speed along z the plunge feed, deviation
  :data:`FORCE_DEVIATION_M` / :data:`FORCE_DEVIATION_RAD` on the other axes; the task frame is set
  again before a move whose tool axis has turned more than :data:`FORCE_FRAME_TURN_DEG` from it
  (the force then stays within cos 5 deg = 99.6 % along the axis); ``end_force_mode()`` after the
  last process move, before the retract.  Approach and retract are outside force mode.
"""

from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING, Any

import numpy as np

from .robotprog import (tcp_T, approach_retract_T, blend_radii_mm, check_vendor, chord_tol_mm, force_control,
                        format_rows, header_texts, require_robot, stops, tool_poses_T)

if TYPE_CHECKING:  # pragma: no cover
    from ..recipe import Recipe
    from ..trajectory.model import Trajectory

__all__ = ["FORCE_DEVIATION_M", "FORCE_DEVIATION_RAD", "FORCE_FRAME_TURN_DEG", "APPROACH_JOINT_SPEED_RAD_S",
           "APPROACH_JOINT_ACCEL_RAD_S2", "pose_rotvec", "program_name", "urscript_program", "write_urscript"]

#: force mode: largest deviation from the programmed pose along the non-compliant axes [m]
FORCE_DEVIATION_M = 0.005
#: force mode: largest deviation about the rotational axes [rad] (10 deg)
FORCE_DEVIATION_RAD = math.radians(10.0)
#: the force frame is set again when the tool axis has turned this far from it [deg]
FORCE_FRAME_TURN_DEG = 5.0
#: the approach ``movej``: joint speed [rad/s] and acceleration [rad/s^2]
APPROACH_JOINT_SPEED_RAD_S = 0.5
APPROACH_JOINT_ACCEL_RAD_S2 = 1.0
_MM_PER_M = 1000.0


def program_name(text: object, prefix: str = "finplan_") -> str:
    """A URScript identifier from a recipe name: ``prefix`` + letters, digits and ``_``."""
    s = re.sub(r"[^A-Za-z0-9_]", "_", str(text)).strip("_") or "program"
    return (prefix + s)[:63]


def pose_rotvec(T: np.ndarray) -> np.ndarray:
    """(n, 6) URScript poses ``[x, y, z, rx, ry, rz]`` [m, rad] of (n, 4, 4) transforms [mm]."""
    from .rotations import rotvecs_of_matrices  # scipy's Rotation.as_rotvec, the same bits, without its import

    T = np.asarray(T, float).reshape(-1, 4, 4)
    out = np.empty((len(T), 6))
    out[:, :3] = T[:, :3, 3] / _MM_PER_M
    out[:, 3:] = rotvecs_of_matrices(T[:, :3, :3])
    return out


_P = "p[%.6f, %.6f, %.6f, %.6f, %.6f, %.6f]"
_DEC6 = (6,) * 6


def _p(row: np.ndarray) -> str:
    return format_rows(_P, np.asarray(row, float)[None, :], _DEC6)[0]


def urscript_program(trajectory: "Trajectory", recipe: "Recipe", *, robot: Any = None, arm: Any = None,
                     joints_rad: np.ndarray | None = None, name: str | None = None) -> str:
    """The URScript program of a trajectory.

    Parameters
    ----------
    trajectory : the timed trajectory (tool frame in the workpiece frame, mm).
    recipe : its recipe (``robot``, ``motion``, ``output``, ``process.force_n``).
    robot : the robot section (default ``recipe.robot``).
    arm : the loaded arm model (its vendor is checked when given).
    joints_rad : (n, 6) float - the joint solution [rad], or None.
    name : the program's name (default from ``recipe.name``).

    Raises :class:`~finplan.errors.InputError` without a robot section or for a non-UR robot.
    """
    from ..errors import InputError
    from ..robots.base import inv_T

    robot = require_robot(recipe, "urscript", robot)
    check_vendor(recipe, "urscript", robot, arm)
    n = trajectory.n
    if not n:
        raise InputError(f"{recipe.source}: the trajectory has no points: no program to write")
    Tw = tool_poses_T(trajectory)
    Tb = inv_T(robot.base_T()) @ Tw  # URScript poses are in the robot base frame
    app, ret = approach_retract_T(Tb, float(recipe.output.safe_height_mm))
    poses = pose_rotvec(Tb)
    stop = stops(trajectory, recipe)
    r_m = blend_radii_mm(Tb[:, :3, 3], stop, chord_tol_mm(trajectory, recipe)) / _MM_PER_M
    from .gcode import cruise_feed_mm_s

    v = cruise_feed_mm_s(trajectory, recipe) / _MM_PER_M
    a = float(recipe.motion.accel_mm_s2) / _MM_PER_M
    v_plunge = min(float(recipe.output.plunge_feed_mm_s) / _MM_PER_M, v)
    force = force_control(recipe)
    tcp = pose_rotvec(tcp_T(robot, recipe))[0]
    extra = ["units: m, rad, m/s, m/s2, N; poses p = x,y,z,rx,ry,rz of the TCP in the robot base frame (rotation vector)",
             f"movep at {v:.6f} m/s, {a:.6f} m/s2, blend radius at most 40 pct of the neighbouring "
             f"moves, 0 at the {int(stop[1:-1].sum())} planned stops",
             (f"force_mode {force:g} N along the tool axis between plunge and retract" if force is not None
              else "no force control: the recipe sets no process.force_n")]
    fname = program_name(name if name is not None else recipe.name)
    out = [f"def {fname}():"]
    out += [f"  # {t}" for t in header_texts(trajectory, recipe, "urscript", n, extra)]
    out.append(f"  set_tcp({_p(tcp)})")
    mass = float(recipe.process.payload.mass_kg)
    if mass > 0:
        cog = np.asarray(recipe.process.payload.cog_mm, float) / _MM_PER_M
        out.append(f"  set_payload({mass:.6f}, [{cog[0]:.6f}, {cog[1]:.6f}, {cog[2]:.6f}])")
    out.append(f"  fp_v = {v:.6f}")
    out.append(f"  fp_a = {a:.6f}")
    out.append(f"  fp_v_plunge = {v_plunge:.6f}")
    app_p, ret_p = _p(pose_rotvec(app)[0]), _p(pose_rotvec(ret)[0])
    if joints_rad is not None:
        q0 = np.asarray(joints_rad, float).reshape(-1, 6)[0]
        qs = ", ".join(f"{x:.6f}" for x in np.round(q0, 6) + 0.0)
        target = f"get_inverse_kin({app_p}, qnear=[{qs}])"
    else:
        target = app_p
    out.append(f"  movej({target}, a={APPROACH_JOINT_ACCEL_RAD_S2:.6f}, v={APPROACH_JOINT_SPEED_RAD_S:.6f})")
    if force is not None:
        out.append("  zero_ftsensor()")
    out.append(f"  movel({_p(poses[0])}, a=fp_a, v=fp_v_plunge)")
    moves = format_rows("  movep(" + _P + ", a=fp_a, v=fp_v, r=%.6f)", np.column_stack([poses, r_m]), (6,) * 7)
    if force is not None:
        limits = f"[{FORCE_DEVIATION_M:.6f}, {FORCE_DEVIATION_M:.6f}, {v_plunge:.6f}, " \
                 f"{FORCE_DEVIATION_RAD:.6f}, {FORCE_DEVIATION_RAD:.6f}, {FORCE_DEVIATION_RAD:.6f}]"
        fm = (f"  force_mode(%s, [0, 0, 1, 0, 0, 0], [0.0, 0.0, {force:.6f}, 0.0, 0.0, 0.0], 2, {limits})")
        out.append("  sleep(0.02)")  # UR: no high deceleration just before entering force mode
        out.append(fm % _p(poses[0]))
        z = Tb[:, :3, 2]
        cos_lim = math.cos(math.radians(FORCE_FRAME_TURN_DEG))
        zc = z[0]
        zl = z.tolist()
        for i in range(1, n):
            zi = zl[i]
            if zi[0] * zc[0] + zi[1] * zc[1] + zi[2] * zc[2] < cos_lim:
                out.append(fm % _p(poses[i]))
                zc = zi
            out.append(moves[i])
        out.append("  end_force_mode()")
    else:
        out += moves[1:]
    out.append(f"  movel({ret_p}, a=fp_a, v=fp_v_plunge)")
    out.append("end")
    return "\n".join(out) + "\n"


def write_urscript(trajectory: "Trajectory", recipe: "Recipe", path: Any, *, robot: Any = None, arm: Any = None,
                   joints_rad: np.ndarray | None = None) -> None:
    """Write :func:`urscript_program` to ``path`` (atomically) or an open text stream, after the limits gate."""
    from ..limits import enforce_trajectory, lift_points_mm
    from .gcode import write_program_text

    text = urscript_program(trajectory, recipe, robot=robot, arm=arm, joints_rad=joints_rad)
    # the approach and retract poses (approach_retract_T) are no trajectory points: checked as well
    enforce_trajectory(trajectory, recipe, what="the URScript program",
                       extra_points_mm=lift_points_mm(trajectory, float(recipe.output.safe_height_mm)))
    write_program_text(text, path)
