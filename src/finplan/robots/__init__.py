"""Robot arms: the kinematic models finplan plans for.

:data:`ARMS` maps the built-in model names to factories (the UR models ship as data in
``robots/data/``); a recipe's ``robot.model`` is one of them or a path to a ``.urdf`` file, loaded
through pinocchio (``pip install 'finplan[robot]'``).  :func:`load_arm` builds the arm of a
:class:`~finplan.robots.spec.RobotSpec` with its limit overrides applied.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import unknown_name
from .base import Arm
from .spec import RobotSpec

__all__ = ["ARMS", "Arm", "RobotSpec", "UrArm", "load_arm"]


def _built_in(name: str) -> Callable[[], Arm]:
    """The factory ``finplan.robots.ur.<name>``, its module imported at the first call (a recipe load
    imports this package for the ``robot:`` grammar; the arms' data load only when an arm is made)."""

    def make() -> Arm:
        from . import ur

        return getattr(ur, name)()

    make.__name__ = make.__qualname__ = name
    make.__doc__ = f"The built-in {name} arm (finplan.robots.ur.{name})."
    return make


#: built-in arm models: name -> factory
ARMS: dict[str, Callable[[], Arm]] = {"ur10": _built_in("ur10"), "ur5e": _built_in("ur5e")}


def __getattr__(name: str) -> object:
    if name in ("UrArm", "ur5e", "ur10"):  # finplan.robots.ur's, imported on first use
        from . import ur

        return getattr(ur, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def load_arm(spec: RobotSpec, base_dir: str | os.PathLike[str] = ".") -> Arm:
    """The arm of a recipe's ``robot:`` section, with its joint limit overrides applied.

    spec : the robot section (``model`` a name of :data:`ARMS` or a ``.urdf`` path).
    base_dir : folder a relative ``.urdf`` path resolves against (a recipe's own paths are
        already absolute).
    """
    model = spec.model
    if model in ARMS:
        arm = ARMS[model]()
    elif model.lower().endswith(".urdf"):
        from .urdf import load_urdf

        p = Path(model)
        arm = load_urdf(p if p.is_absolute() else Path(base_dir) / p)
    else:
        raise unknown_name("robot model", model, sorted(ARMS))
    overrides = {}
    for key, attr in (("joint_min_deg", "joint_min_rad"), ("joint_max_deg", "joint_max_rad"),
                      ("max_joint_speed_deg_s", "max_joint_speed_rad_s"),
                      ("max_joint_accel_deg_s2", "max_joint_accel_rad_s2")):
        value = getattr(spec, key)
        if value is not None:
            if len(value) != arm.n_joints:
                from ..errors import RecipeError

                raise RecipeError(f"robot.{key}: needs one value per joint of {arm.name} ({arm.n_joints}), "
                                  f"got {len(value)}")
            overrides[attr] = np.radians(np.asarray(value, dtype=float))
    return arm.with_limits(**overrides) if overrides else arm  # type: ignore[attr-defined]
