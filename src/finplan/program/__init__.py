"""Trajectory -> program text and files: CSV/JSON poses, G-code, robot programs (URScript .script,
KUKA KRL .src/.dat, ABB RAPID .mod: the recipe's robot: section and its joint solution).

The writer is picked by the output file's extension (:data:`WRITERS`);
every file is written atomically.  Every writer passes the machine-limits
gate once before it writes (:func:`finplan.limits.enforce_trajectory`: the
trajectory, and for G-code the program's own moves and feeds); a recipe
without ``machine:`` limits writes with an
:class:`~finplan.limits.UncheckedLimitsWarning`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Callable, TextIO

from ..errors import FileInputError, unknown_name

if TYPE_CHECKING:  # pragma: no cover
    from ..recipe import Recipe
    from ..trajectory.model import Trajectory


def _csv(tr: "Trajectory", recipe: "Recipe", path: Path) -> None:
    from ..limits import enforce_trajectory
    from .poses import write_csv

    enforce_trajectory(tr, recipe, what="the trajectory")
    write_csv(tr, path, max(6, recipe.output.decimals))


def _json(tr: "Trajectory", recipe: "Recipe", path: Path) -> None:
    from ..limits import enforce_trajectory
    from .poses import write_json

    enforce_trajectory(tr, recipe, what="the trajectory")
    write_json(tr, path, max(6, recipe.output.decimals))


def _parquet(tr: "Trajectory", recipe: "Recipe", path: Path) -> None:
    from ..limits import enforce_trajectory
    from .poses import write_parquet

    # the gate runs while pyarrow writes the temporary file: the file takes its name only if it passed
    write_parquet(tr, path, gate=lambda: enforce_trajectory(tr, recipe, what="the trajectory"))


def _gcode(tr: "Trajectory", recipe: "Recipe", path: Path) -> None:
    from .gcode import write_gcode

    write_gcode(tr, recipe, path)


def robot_context(trajectory: "Trajectory", recipe: "Recipe", dialect: str, *, need_joints: bool):
    """``(robot, arm, joints_rad, trajectory)`` a robot program is written from.

    The recipe's ``robot:`` section (an error without one), its arm model (whose vendor must be the
    dialect's: a URScript program for a KUKA is an error) and, from
    :func:`finplan.kinematics.joints.solve_path`, the joint solution (the configuration flags of KRL
    and RAPID; the start branch of URScript); a pose the arm does not reach is an error.  When the
    solution turns the tool about its axis (a round tool's free spin), the returned trajectory's
    frames carry the same turn, so poses and flags agree.
    """
    import dataclasses

    import numpy as np

    from ..errors import InputError
    from ..robots import load_arm
    from .robotprog import check_vendor, require_robot, tcp_T

    robot = require_robot(recipe, dialect)
    check_vendor(recipe, dialect, robot)  # by the model's name first: no model is loaded for a wrong language
    arm = load_arm(robot, recipe.base_dir)
    check_vendor(recipe, dialect, robot, arm)
    from ..kinematics.joints import solve_path

    jp = solve_path(arm, robot, trajectory, retime=False, tcp_T=tcp_T(robot, recipe))
    bad = ~np.asarray(jp.reachable, bool)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(f"{recipe.source}: {int(bad.sum())} of {trajectory.n} poses are out of reach of "
                         f"{arm.name}, first at path point {i} (t {float(trajectory.t_s[i]):.3f} s): "
                         f"{jp.reason[i]}; nothing was written (see finplan path reach)")
    off = float(getattr(jp, "spin_offset_rad", 0.0) or 0.0)
    if off:
        from scipy.spatial.transform import Rotation

        q = np.asarray(trajectory.quats_wxyz, float)
        r = Rotation.from_quat(q[:, [1, 2, 3, 0]]) * Rotation.from_rotvec([0.0, 0.0, off])
        trajectory = dataclasses.replace(trajectory, quats_wxyz=r.as_quat()[:, [3, 0, 1, 2]])
    return robot, arm, np.asarray(jp.q_rad, float), trajectory


def _urscript(tr: "Trajectory", recipe: "Recipe", path: Path) -> None:
    from .urscript import write_urscript

    robot, arm, q, tr = robot_context(tr, recipe, "urscript", need_joints=False)
    write_urscript(tr, recipe, path, robot=robot, arm=arm, joints_rad=q)


def _krl(tr: "Trajectory", recipe: "Recipe", path: Path) -> None:
    from .krl import write_krl

    robot, arm, q, tr = robot_context(tr, recipe, "krl", need_joints=True)
    write_krl(tr, recipe, path, robot=robot, arm=arm, joints_rad=q)


def _rapid(tr: "Trajectory", recipe: "Recipe", path: Path) -> None:
    from .rapid import write_rapid

    robot, arm, q, tr = robot_context(tr, recipe, "rapid", need_joints=True)
    write_rapid(tr, recipe, path, robot=robot, arm=arm, joints_rad=q)


#: file extension -> writer(trajectory, recipe, path)
WRITERS: dict[str, Callable[["Trajectory", "Recipe", Path], None]] = {
    ".csv": _csv, ".json": _json, ".ngc": _gcode, ".nc": _gcode, ".gcode": _gcode,
    ".parquet": _parquet, ".script": _urscript, ".src": _krl, ".mod": _rapid,
}

#: robot program extension -> its writer family (:data:`finplan.program.robotprog.WRITER_VENDOR`)
ROBOT_DIALECTS: dict[str, str] = {".script": "urscript", ".src": "krl", ".mod": "rapid"}


#: text format name -> the extension whose writer writes it (``write_trajectory(..., fmt=)``, ``-o -``)
FORMATS: dict[str, str] = {"csv": ".csv", "json": ".json", "gcode": ".ngc", "urscript": ".script"}


def writer_for(path: str | os.PathLike[str]) -> Callable[["Trajectory", "Recipe", Path], None]:
    """The writer for ``path``'s extension; an unknown one lists the known ones."""
    ext = Path(path).suffix.lower()
    if ext not in WRITERS:
        raise unknown_name("output format", ext or Path(path).name, list(WRITERS))
    return WRITERS[ext]


def format_writer(fmt: str) -> Callable[["Trajectory", "Recipe", Path], None]:
    """The writer of a format named in :data:`FORMATS` (``csv``, ``json``, ``gcode``)."""
    if fmt not in FORMATS:
        raise unknown_name("output format", fmt, list(FORMATS))
    return WRITERS[FORMATS[fmt]]


def write_trajectory(trajectory: "Trajectory", recipe: "Recipe", path: "str | os.PathLike[str] | TextIO", *,
                     fmt: str | None = None) -> "Path | None":
    """Write the trajectory to a file (atomically) or to an open text stream such as ``sys.stdout``.

    The format is ``fmt`` (a :data:`FORMATS` name) or else ``path``'s extension;
    a stream needs ``fmt``.  Returns the path written, or None for a stream.
    """
    from .poses import is_text_stream

    if is_text_stream(path):
        if fmt is None:
            raise TypeError(f"write_trajectory: a stream needs fmt= (one of {', '.join(FORMATS)})")
        format_writer(fmt)(trajectory, recipe, path)  # type: ignore[arg-type]
        return None
    p = Path(path)
    (format_writer(fmt) if fmt is not None else writer_for(p))(trajectory, recipe, p)
    return p


def read_trajectory(path: str | os.PathLike[str]) -> "Trajectory":
    """Read a trajectory CSV, JSON or Parquet file written by finplan."""
    from .poses import read_csv, read_json, read_parquet

    ext = Path(path).suffix.lower()
    if ext == ".csv":
        return read_csv(path)
    if ext == ".json":
        return read_json(path)
    if ext == ".parquet":
        return read_parquet(path)
    raise FileInputError(f"{path}: cannot read a trajectory from a '{ext}' file; give a .csv, .json or .parquet "
                         f"written by finplan path generate")


__all__ = ["FORMATS", "ROBOT_DIALECTS", "WRITERS", "robot_context", "format_writer", "read_trajectory", "write_trajectory", "writer_for"]
