"""ABB RAPID from a trajectory: a ``MODULE`` (``.mod``), split into part modules past a line budget.

* ``robtarget [[x, y, z], [q1, q2, q3, q4], [cf1, cf4, cf6, cfx], [9E9 x 6]]``: mm, a unit
  quaternion with w first (q1 = w), in the work object ``fp_wobj`` (user frame = the workpiece frame
  seen from the robot base, ``inv(robot.base)``); the tool ``fp_tool`` is ``robot.tcp`` with the
  process payload's mass and centre of gravity.
* confdata from the joint solution (:func:`confdata`): cf1, cf4, cf6 the quadrants
  ``floor(q / 90 deg)`` of joints 1, 4 and 6; cfx (RAPID reference, ``confdata``, robots with six
  axes) = 4 * (wrist centre behind axis 1) + 2 * (wrist centre behind the lower arm) + (axis 5
  negative): 0-7.
* Data declared in the module: ``speeddata`` (cruise feed and plunge feed, mm/s), ``zonedata`` for
  each blend distance used (``fp_z<mm>``, at most 40 % of either neighbouring move, as URScript's
  rule); stops are ``fine``, the one predefined zone name used.  ``MoveJ`` to the approach target,
  ``MoveL`` along the path.
* Force (a recipe that sets ``process.force_n``; the Force Control option): ``FCCalib`` with the
  payload's loaddata off the part, ``FCPress1LStart`` to the first target pressing along the tool z
  with the recipe's force, ``FCPressL`` along the path, ``FCPressEnd`` out to the retract target.
* Split: a module stays within ``line_budget`` lines; the main module ``NAME`` declares the
  shared data and its ``main`` calls the parts' procedures ``fp_part01`` ... (modules ``NAME_P01``).
* Numbers: RAPID's num is 32-bit: mm with 3 decimals, quaternions with 6.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InputError
from .robotprog import (check_line_budget, write_program_files, tcp_T, approach_retract_T, axis_point_mm, blend_radii_mm, check_vendor, chord_tol_mm,
                        force_control, format_rows, header_texts, require_robot, stops, tool_poses_T,
                        wrist_point_mm)

if TYPE_CHECKING:  # pragma: no cover
    from ..recipe import Recipe
    from ..trajectory.model import Trajectory

__all__ = ["PREDEFINED_ZONES", "RAPID_IDENT_MAX", "RAPID_LINE_BUDGET", "RapidProgram", "confdata",
           "quat_wxyz", "rapid_program", "write_rapid"]

#: longest RAPID name
RAPID_IDENT_MAX = 32
#: lines of one module
RAPID_LINE_BUDGET = 5000
#: the zone names RAPID predefines
PREDEFINED_ZONES = ("fine", "z0", "z1", "z5", "z10", "z15", "z20", "z30", "z40", "z50", "z60", "z80", "z100",
                    "z150", "z200")
#: the tool's mass when the recipe's payload has none [kg] (RAPID refuses a tool of no mass)
MIN_TOOL_MASS_KG = 0.001
#: orientation and external-axis speeds of the speeddata [deg/s, mm/s, deg/s]
V_ORI_DEG_S, V_LEAX_MM_S, V_REAX_DEG_S = 90.0, 5000.0, 1000.0
#: approach MoveJ speed [mm/s]
V_APPROACH_MM_S = 100.0
#: the largest coordinate 3 decimals carry in a 32-bit num [mm]
RAPID_COORD_MAX_MM = 9999.999
_IDENT = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_RT = "[[%.3f,%.3f,%.3f],[%.6f,%.6f,%.6f,%.6f],[%d,%d,%d,%d],[9E9,9E9,9E9,9E9,9E9,9E9]]"


def quat_wxyz(R: np.ndarray) -> np.ndarray:
    """(n, 4) unit quaternions (w, x, y, z), w >= 0, of (n, 3, 3) rotations."""
    from .rotations import quats_of_matrices  # scipy's Rotation.from_matrix(R).as_quat(), the same bits

    xyzw = quats_of_matrices(np.asarray(R, float).reshape(-1, 3, 3))  # scipy's order: (x, y, z, w)
    q = xyzw[:, [3, 0, 1, 2]]
    return q * np.where(q[:, :1] < 0, -1.0, 1.0)


def confdata(q_rad: np.ndarray, arm: Any) -> np.ndarray:
    """(n, 4) int ``[cf1, cf4, cf6, cfx]`` of ABB joint angles ((n, 6) [rad]); ``arm`` gives the wrist centre."""
    q = np.asarray(q_rad, float).reshape(-1, 6)
    quad = np.floor(q[:, [0, 3, 5]] / (math.pi / 2)).astype(np.int64)
    q1 = q.copy()
    q1[:, 0] = 0.0  # wrist centre in the frame turning with axis 1
    w1 = wrist_point_mm(arm, q1)
    behind1 = w1[:, 0] < 0
    # and with axis 2 turned back (the lower arm standing as at zero): w1 turned by -q2 about axis 2
    c2, u2 = axis_point_mm(arm, np.zeros(6), 1)
    if u2 @ _turn_dir(arm, c2, u2) < 0:
        u2 = -u2
    d = w1 - c2
    ang = -q[:, 1]
    cos, sin = np.cos(ang)[:, None], np.sin(ang)[:, None]
    w2 = c2 + d * cos + np.cross(u2, d) * sin + np.outer(d @ u2, u2) * (1 - cos)
    behind2 = w2[:, 0] < c2[0]
    cfx = 4 * behind1.astype(np.int64) + 2 * behind2.astype(np.int64) + (q[:, 4] < 0).astype(np.int64)
    return np.column_stack([quad, cfx])


def _turn_dir(arm: Any, c2: np.ndarray, u2: np.ndarray) -> np.ndarray:
    """The direction axis 2 turns a positive angle about (right hand), from the flange's motion."""
    from .robotprog import _axis_rows

    q = np.zeros((1, 6))
    q[0, 1] = 0.0
    A, t = _axis_rows(arm, q, arm.fk(q), 1)  # a quarter turn: R - I = -A
    R = np.eye(3) - A[0]
    return np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2  # sin(90 deg) * axis


def _check_ident(name: str, what: str, source: str) -> str:
    if not _IDENT.match(name) or len(name) > RAPID_IDENT_MAX:
        raise InputError(f"{source}: {what} '{name}' is not a RAPID name (a letter, then letters, digits and _, "
                         f"at most {RAPID_IDENT_MAX} characters): rename the output file")
    return name


@dataclass(frozen=True)
class RapidProgram:
    """The modules of a RAPID program: ``files`` maps a file name (``NAME.mod``, parts) to its text."""

    name: str
    files: dict[str, str]


def _zone_name(r_mm: float) -> str:
    return "fp_z" + f"{r_mm:.3f}".rstrip("0").rstrip(".").replace(".", "_")


def _pose(T: np.ndarray) -> str:
    q = quat_wxyz(T[:3, :3])[0]
    return format_rows("[[%.3f,%.3f,%.3f],[%.6f,%.6f,%.6f,%.6f]]", np.r_[T[:3, 3], q][None, :],
                       (3, 3, 3, 6, 6, 6, 6))[0]


def _nearest_branch(arm: Any, T_flange: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    from .krl import _nearest_branch as nb

    return nb(arm, T_flange, q_ref)


def rapid_program(trajectory: "Trajectory", recipe: "Recipe", name: str, *, joints_rad: np.ndarray, arm: Any,
                  robot: Any = None, line_budget: int = RAPID_LINE_BUDGET) -> RapidProgram:
    """The RAPID modules of a trajectory: ``NAME.mod`` and, past ``line_budget``, ``NAME_Pkk.mod``.

    joints_rad : (n, 6) float - the joint solution [rad] (confdata); ``arm`` its model.
    """
    from ..robots.base import inv_T
    from .gcode import cruise_feed_mm_s

    robot = require_robot(recipe, "rapid", robot)
    check_vendor(recipe, "rapid", robot, arm)
    src = recipe.source
    _check_ident(name, "module name", src)
    n = trajectory.n
    if not n:
        raise InputError(f"{src}: the trajectory has no points: no program to write")
    q = np.asarray(joints_rad, float)
    if q.shape != (n, 6) or np.isnan(q).any():
        raise InputError(f"{src}: the RAPID program needs a joint solution for every pose ((n, 6) without NaN, "
                         f"n = {n}), got shape {q.shape}")
    Tw = tool_poses_T(trajectory)
    app, ret = approach_retract_T(Tw, float(recipe.output.safe_height_mm))
    big = np.abs(np.concatenate([Tw[:, :3, 3], app[None, :3, 3], ret[None, :3, 3]])).max()
    if big > RAPID_COORD_MAX_MM:
        raise InputError(f"{src}: a coordinate of {big:.1f} mm: RAPID's 32-bit num holds 0.001 mm only below "
                         f"{RAPID_COORD_MAX_MM:.0f} mm")
    cf = confdata(q, arm)
    to_flange = lambda T: inv_T(robot.base_T()) @ T @ inv_T(tcp_T(robot, recipe))  # noqa: E731
    q_ar = np.stack([_nearest_branch(arm, to_flange(app), q[0]), _nearest_branch(arm, to_flange(ret), q[-1])])
    cf_ar = confdata(q_ar, arm)
    stop = stops(trajectory, recipe)
    r = blend_radii_mm(Tw[:, :3, 3], stop, chord_tol_mm(trajectory, recipe))
    r = np.round(r, 3)  # the zone names carry 3 decimals
    v_mm_s = cruise_feed_mm_s(trajectory, recipe)
    v_plunge = min(float(recipe.output.plunge_feed_mm_s), v_mm_s)
    force = force_control(recipe)
    pay = recipe.process.payload
    mass = max(float(pay.mass_kg), MIN_TOOL_MASS_KG)
    cog = tuple(float(c) for c in pay.cog_mm)

    extra = ["units: mm, mm/s, N; robtargets in fp_wobj (the workpiece frame), quaternions w first",
             f"MoveL at {v_mm_s:.3f} mm/s, zones at most 40 pct of the neighbouring moves, fine at the "
             f"{int(stop[1:-1].sum())} planned stops",
             (f"Force Control: FCPress along the tool z at {force:g} N between approach and retract"
              if force is not None else "no force control: the recipe sets no process.force_n")]
    if float(pay.mass_kg) <= 0:
        extra.append(f"tool mass unknown (process.payload.mass_kg 0): {MIN_TOOL_MASS_KG} kg written, set the real load")
    head = [f"  ! {t}" for t in header_texts(trajectory, recipe, "rapid", n, extra)]

    pts = format_rows(_RT, np.column_stack([Tw[:, :3, 3], quat_wxyz(Tw[:, :3, :3]), cf]),
                      (3, 3, 3, 6, 6, 6, 6, 0, 0, 0, 0))
    ar = format_rows(_RT, np.column_stack([np.stack([app, ret])[:, :3, 3], quat_wxyz(np.stack([app, ret])[:, :3, :3]),
                                           cf_ar]), (3, 3, 3, 6, 6, 6, 6, 0, 0, 0, 0))
    used = sorted({float(x) for x in r[1:] if x > 0})
    zones = {x: _zone_name(x) for x in used}
    zone_of = ["fine" if x <= 0 else zones[float(x)] for x in r.tolist()]
    load = f"[{mass:.3f},[{cog[0]:.3f},{cog[1]:.3f},{cog[2]:.3f}],[1,0,0,0],0,0,0]"
    decl = [f"  PERS tooldata fp_tool:=[TRUE,{_pose(tcp_T(robot, recipe))},{load}];",
            f"  PERS wobjdata fp_wobj:=[FALSE,TRUE,\"\",{_pose(inv_T(robot.base_T()))},[[0,0,0],[1,0,0,0]]];",
            f"  CONST speeddata fp_v:=[{v_mm_s:.3f},{V_ORI_DEG_S:.1f},{V_LEAX_MM_S:.1f},{V_REAX_DEG_S:.1f}];",
            f"  CONST speeddata fp_vplunge:=[{v_plunge:.3f},{V_ORI_DEG_S:.1f},{V_LEAX_MM_S:.1f},{V_REAX_DEG_S:.1f}];",
            f"  CONST speeddata fp_vapp:=[{V_APPROACH_MM_S:.3f},{V_ORI_DEG_S:.1f},{V_LEAX_MM_S:.1f},{V_REAX_DEG_S:.1f}];"]
    if force is not None:
        decl.append(f"  PERS loaddata fp_load:={load};")
    for x, zn in zones.items():
        # [finep, pzone_tcp, pzone_ori, pzone_eax, zone_ori, zone_leax, zone_reax]: mm, mm, mm, deg, mm, deg
        decl.append(f"  CONST zonedata {zn}:=[FALSE,{x:.3f},{x:.3f},{x:.3f},0.1,{x:.3f},0.1];")
    decl += [f"  CONST robtarget fp_app:={ar[0]};", f"  CONST robtarget fp_ret:={ar[1]};",
             f"  CONST robtarget fp_p0:={pts[0]};"]
    tw = " \\WObj:=fp_wobj;"
    F = f"{force:.3f}" if force is not None else ""

    def move(i: int, label: str) -> str:
        if force is not None:
            return f"    FCPressL {label},fp_v,{F},{zone_of[i]},fp_tool{tw}"
        return f"    MoveL {label},fp_v,{zone_of[i]},fp_tool{tw}"

    start = [f"    MoveJ fp_app,fp_vapp,fine,fp_tool{tw}"]
    if force is not None:
        start += ["    FCCalib fp_load;",
                  f"    FCPress1LStart fp_p0,fp_vplunge,\\Fz:={F},{F},fine,fp_tool{tw}"]
        end = [f"    FCPressEnd fp_ret,fp_vplunge,fp_tool{tw}"]
    else:
        start += [f"    MoveL fp_p0,fp_vplunge,fine,fp_tool{tw}"]
        end = [f"    MoveL fp_ret,fp_vplunge,fine,fp_tool{tw}"]
    idx_all = np.arange(1, n)
    fixed = 1 + len(head) + len(decl) + 2 + len(start) + len(end) + 2  # MODULE, PROC/ENDPROC, ENDMODULE
    files: dict[str, str] = {}
    if fixed + 2 * (n - 1) <= line_budget:
        body = [f"  CONST robtarget fp_p{i}:={pts[i]};" for i in idx_all.tolist()]
        lines = [f"MODULE {name}"] + head + decl + body + ["  PROC main()"] + start
        lines += [move(i, f"fp_p{i}") for i in idx_all.tolist()] + end + ["  ENDPROC", "ENDMODULE"]
        files[f"{name}.mod"] = "\n".join(lines) + "\n"
        return RapidProgram(name, files)
    per = max((line_budget - 1 - 2 - 1 - 2) // 2, 1)  # MODULE, header line + part line, PROC/ENDPROC, ENDMODULE
    parts = [idx_all[k:k + per] for k in range(0, len(idx_all), per)]
    if len(parts) > 99:
        raise InputError(f"{src}: {len(parts)} RAPID modules of {line_budget} lines: raise the line budget")
    _check_ident(f"{name}_P{len(parts):02d}", "module name", src)
    calls = []
    for k, idx in enumerate(parts, start=1):
        mname, pname = f"{name}_P{k:02d}", f"fp_part{k:02d}"
        lines = [f"MODULE {mname}", head[0], f"  ! part {k} of {len(parts)}: samples {idx[0]} to {idx[-1]}"]
        lines += [f"  LOCAL CONST robtarget p{j}:={pts[i]};" for j, i in enumerate(idx.tolist(), start=1)]
        lines += [f"  PROC {pname}()"] + [move(i, f"p{j}") for j, i in enumerate(idx.tolist(), start=1)]
        lines += ["  ENDPROC", "ENDMODULE"]
        files[f"{mname}.mod"] = "\n".join(lines) + "\n"
        calls.append(f"    {pname};")
    main = [f"MODULE {name}"] + head + decl + ["  PROC main()"] + start + calls + end + ["  ENDPROC", "ENDMODULE"]
    files = {f"{name}.mod": "\n".join(main) + "\n", **files}
    check_line_budget(files, line_budget, src)
    return RapidProgram(name, files)


def write_rapid(trajectory: "Trajectory", recipe: "Recipe", path: Any, *, joints_rad: np.ndarray, arm: Any,
                robot: Any = None, line_budget: int = RAPID_LINE_BUDGET) -> list[Path]:
    """Write the RAPID modules beside ``path`` (``NAME.mod``; its stem names the module) after the limits gate."""
    prog = rapid_program(trajectory, recipe, Path(path).stem, joints_rad=joints_rad, arm=arm, robot=robot,
                         line_budget=line_budget)
    return write_program_files(prog.files, path, trajectory, recipe, "the RAPID program")
