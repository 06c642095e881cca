"""Machine limits checked against a plan before any backend acts.

The recipe's ``machine:`` section (:class:`finplan.campaign.spec.MachineSpec`)
bounds the path speed, tangential acceleration and jerk, the commanded forces
(``process.force_n`` and ``process.force_start_n``, the command before
``process.step_s``), the actuator current (force / K_F) and the workspace box.
A limit left out (``None``) is not checked.  Positions, orientations, times and
feeds that are not finite (NaN, infinite) are refused whatever the limits
(:func:`check_finite`: a NaN compares false with every limit).  With ``machine.kinematics: hybrid-bonnet`` (seed
004's machine) the plan is also checked in joint space: limb reach, actuator
strokes, head angles and joint speeds (:func:`finplan.kinematics.hybrid.check_hybrid`).
With a ``robot:`` section the path is also checked on the arm
(:func:`finplan.kinematics.reach.check_robot`): reach, joint limits, joint
speeds and accelerations, singularities and clearance to the part and fixtures.

>>> report = check_limits(plan)            # doctest: +SKIP
>>> report.ok, [v.message for v in report.violations]   # doctest: +SKIP
(False, ['feed 37.5 mm/s at path point 17 (x 1.2, y 3.4, z 0 mm, t 0.51 s) exceeds machine.max_feed_mm_s 30'])
>>> enforce_limits(plan)                   # raises LimitError; nothing is sent

One gate: :func:`enforce_limits` for a plan (what :func:`finplan.backends.dispatch`
runs), :func:`enforce_trajectory` for a trajectory written to a file (what
:func:`finplan.program.write_trajectory` runs), :func:`check_program` for the
moves and feeds of a G-code text (approach and retract included, which the
trajectory does not hold).  Every comparison goes through :func:`exceeds`.
Without any limit set, :func:`warn_unchecked` warns
(:class:`UncheckedLimitsWarning`, naming what is not checked).

Jerk is the forward difference of the tangential acceleration between
samples: for a jerk-limited profile it never exceeds the true jerk bound, for
a trapezoid profile (infinite jerk at the phase changes) it is large, as it
should be when a machine states a jerk limit.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Iterable, Sequence

from .errors import FinplanWarning, LimitError
from .tolerances import TOL

if TYPE_CHECKING:  # pragma: no cover
    from .campaign.spec import MachineSpec
    from .planning import Plan
    from .recipe import Recipe
    from .trajectory.model import Trajectory

__all__ = ["LimitViolation", "LimitReport", "UncheckedLimitsWarning", "check_limits", "check_constants",
           "check_trajectory",
           "check_finite", "check_points", "check_program", "enforce_limits", "enforce_trajectory", "exceeds",
           "has_limits", "lift_points_mm",
           "unchecked_limits", "warn_unchecked", "LIMIT_RTOL", "LIMIT_NAMES"]

#: relative slack on every limit (a value planned exactly at the limit passes)
LIMIT_RTOL = TOL.limit_rel

#: MachineSpec attribute -> the short name reports use
LIMIT_NAMES = {"max_feed_mm_s": "feed", "max_accel_mm_s2": "accel", "max_jerk_mm_s3": "jerk",
               "max_force_n": "force", "max_current_a": "current", "workspace_mm": "workspace"}


class UncheckedLimitsWarning(FinplanWarning):
    """A program is written or a plan dispatched with no ``machine:`` limit to check it against."""


def exceeds(value: Any, limit: float) -> Any:
    """``value > limit`` beyond the relative slack :data:`LIMIT_RTOL` (scalars or arrays): the one comparison."""
    return value > limit * (1 + LIMIT_RTOL)


def has_limits(machine: "MachineSpec") -> bool:
    """True when the ``machine:`` section sets at least one limit (a hybrid machine's joints are limits)."""
    return (any(getattr(machine, attr) is not None for attr in LIMIT_NAMES)
            or getattr(machine, "kinematics", "cartesian") == "hybrid-bonnet")


def unchecked_limits(machine: "MachineSpec") -> tuple[str, ...]:
    """The ``machine.`` keys left out (not checked)."""
    return tuple(f"machine.{attr}" for attr in LIMIT_NAMES if getattr(machine, attr) is None)


def unchecked_message(machine: "MachineSpec", source: str = "", what: str = "the program") -> str:
    head = f"{source}: " if source else ""
    return (f"{head}no machine: limits set, {what} is not checked against any machine: "
            f"{', '.join(unchecked_limits(machine))} unchecked (add a machine: section)")


def warn_unchecked(machine: "MachineSpec", source: str = "", what: str = "the program") -> bool:
    """Warn (:class:`UncheckedLimitsWarning`) when ``machine`` sets no limit at all; True if it warned."""
    import warnings

    if has_limits(machine):
        return False
    warnings.warn(unchecked_message(machine, source, what), UncheckedLimitsWarning, stacklevel=3)
    return True


@dataclass(frozen=True)
class LimitViolation:
    """The worst breach of one limit.

    quantity : "feed", "accel", "jerk", "force", "current", "workspace x" ...
    value : the worst value found, in ``unit``.
    limit : the limit it exceeds, in ``unit``.
    unit : "mm/s", "mm/s^2", "mm/s^3", "N", "A" or "mm".
    key : the recipe key of the limit (``machine.max_feed_mm_s``).
    index : path point (trajectory sample) where it happens, None for a constant.
    point_mm : (x, y, z) of that point [mm], None for a constant.
    t_s : time of that point [s], None for a constant.
    count : number of path points (program lines) beyond the limit.
    line : program line of the worst breach, for a check of a G-code text (else None).
    text : what is wrong, for a breach that is no value against a limit (``out of reach``): the
        message is then ``<quantity>: <text> at path point ...``.
    """

    quantity: str
    value: float
    limit: float
    unit: str
    key: str
    index: int | None = None
    point_mm: tuple[float, float, float] | None = None
    t_s: float | None = None
    count: int = 1
    line: int | None = None
    text: str | None = None

    @property
    def message(self) -> str:
        lower = (self.quantity.startswith(("workspace", "clearance")) or self.key.endswith(" min")
                 or self.key.startswith("robot.joint_min"))  # a lower bound
        side = "below" if lower and self.value < self.limit else "exceeds"
        if self.line is not None:
            more = f" (and {self.count - 1} more line{'s' if self.count > 2 else ''})" if self.count > 1 else ""
            return (f"program line {self.line}: {self.quantity} {self.value:.6g} {self.unit} {side} {self.key} "
                    f"{self.limit:.6g}{more}")
        where = ""
        if self.index is not None or self.point_mm is not None:  # a position of no path point: no index
            x, y, z = self.point_mm or (float("nan"),) * 3
            where = f" at path point {self.index} (" if self.index is not None else " at ("
            where += f"x {x:.6g}, y {y:.6g}, z {z:.6g} mm"
            where += f", t {self.t_s:.6g} s)" if self.t_s is not None else ")"
            if self.count > 1:
                where += f" and {self.count - 1} more point{'s' if self.count > 2 else ''}"
        if self.text is not None:
            return f"{self.quantity}: {self.text}{where}"
        return f"{self.quantity} {self.value:.6g} {self.unit}{where} {side} {self.key} {self.limit:.6g}"


@dataclass(frozen=True)
class LimitReport:
    """Result of a limit check: every limit checked, and the breached ones."""

    checked: tuple[str, ...]
    violations: tuple[LimitViolation, ...]

    @property
    def ok(self) -> bool:
        return not self.violations

    @property
    def unchecked(self) -> tuple[str, ...]:
        """The limits not checked (left out of ``machine:``), by their short names."""
        return tuple(name for name in LIMIT_NAMES.values() if name not in self.checked)

    def message(self, source: str = "", outcome: str = "nothing was sent") -> str:
        head = f"{source}: " if source else ""
        if self.ok:
            if not self.checked:
                return (f"{head}no machine limits set: {', '.join(self.unchecked)} not checked "
                        f"(add a machine: section)")
            return f"{head}within machine limits ({', '.join(self.checked)})"
        parts = "; ".join(v.message for v in self.violations)
        return f"{head}{parts}; {outcome}"

    def to_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "checked": list(self.checked), "unchecked": list(self.unchecked),
                "violations": [dict(v.__dict__, message=v.message) for v in self.violations]}


def _worst(quantity: str, unit: str, key: str, values: Any, limit: float, points: Any, t: Any,
           offset: int = 0) -> LimitViolation | None:
    import numpy as np

    bad = exceeds(values, limit)
    if not bad.any():
        return None
    i = int(np.argmax(np.where(bad, values, -np.inf)))
    j = i + offset
    return LimitViolation(quantity, float(values[i]), float(limit), unit, key, j,
                          tuple(float(c) for c in points[j]), float(t[j]), int(bad.sum()))


def check_points(points_mm: Any, machine: "MachineSpec", t_s: Any = None,
                 what: str = "workspace") -> list[LimitViolation]:
    """Workspace-box check of ``points_mm`` ((n, 3) float [mm]); one violation per breached box face.

    what : ``workspace`` for path points (the violation names its index), another name (``approach/retract``)
        for positions that are no path point (the violation gives the position only).
    """
    import numpy as np

    if machine.workspace_mm is None:
        return []
    p = np.asarray(points_mm, float).reshape(-1, 3)
    if not len(p):
        return []
    t = np.full(len(p), np.nan) if t_s is None else np.asarray(t_s, float)
    lo, hi = (np.asarray(b, float) for b in machine.workspace_mm)
    out = []
    on_path = what == "workspace"
    for axis, name in enumerate("xyz"):
        above = p[:, axis] > hi[axis] + TOL.length_mm
        if above.any():
            i = int(np.argmax(np.where(above, p[:, axis], -np.inf)))
            out.append(LimitViolation(f"{what} {name}", float(p[i, axis]), float(hi[axis]), "mm",
                                      f"machine.workspace_mm max {name}", i if on_path else None,
                                      tuple(map(float, p[i])), None if np.isnan(t[i]) else float(t[i]),
                                      int(above.sum())))
        below = p[:, axis] < lo[axis] - TOL.length_mm
        if below.any():
            i = int(np.argmin(np.where(below, p[:, axis], np.inf)))
            out.append(LimitViolation(f"{what} {name}", float(p[i, axis]), float(lo[axis]), "mm",
                                      f"machine.workspace_mm min {name}", i if on_path else None,
                                      tuple(map(float, p[i])), None if np.isnan(t[i]) else float(t[i]),
                                      int(below.sum())))
    return out


#: the key of a violation of :func:`check_finite` (no machine limit: a value that is no number)
FINITE_KEY = "finite"


def check_finite(traj: "Trajectory") -> list[LimitViolation]:
    """Positions, orientations, times and feeds of a trajectory that are not finite (NaN or infinite).

    Checked whatever the ``machine:`` section sets: a NaN compares false with every limit, so no
    other check could see it.  One violation per quantity, at its first bad sample.
    """
    import numpy as np

    out: list[LimitViolation] = []
    n = traj.n
    if n == 0:
        return out
    t = np.asarray(traj.t_s, float)
    p = np.asarray(traj.points_mm, float).reshape(n, -1)
    for quantity, values in (("position", p), ("orientation", traj.quats_wxyz), ("time", t),
                             ("feed", traj.feed_mm_s)):
        values = np.asarray(values, float)
        # a sum of finite numbers is never NaN; a NaN or an infinity among them makes the sum non-finite:
        # one pass without temporaries answers the usual case (an overflow only sends it on to the search)
        with np.errstate(over="ignore", invalid="ignore"):
            total = np.add.reduce(values, axis=None)
        if np.isfinite(total):
            continue
        bad = ~np.isfinite(values.reshape(n, -1)).all(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            out.append(LimitViolation(quantity, float("nan"), float("nan"), "", FINITE_KEY, i,
                                      tuple(float(c) for c in p[i, :3]), float(t[i]), int(bad.sum()),
                                      text="not finite (NaN or infinite)"))
    return out


def check_trajectory(traj: "Trajectory", machine: "MachineSpec") -> list[LimitViolation]:
    """Finiteness (:func:`check_finite`), then feed, tangential acceleration, jerk and workspace of a
    trajectory; a trajectory with non-finite values gets only those violations."""
    import numpy as np

    out: list[LimitViolation] = check_finite(traj)
    if traj.n == 0 or out:
        return out
    t, p = np.asarray(traj.t_s, float), np.asarray(traj.points_mm, float)
    if machine.max_feed_mm_s is not None:
        v = _worst("feed", "mm/s", "machine.max_feed_mm_s", np.abs(np.asarray(traj.feed_mm_s, float)),
                   machine.max_feed_mm_s, p, t)
        out += [v] if v else []
    acc = np.abs(np.asarray(traj.accel_mm_s2, float))
    if machine.max_accel_mm_s2 is not None:
        v = _worst("accel", "mm/s^2", "machine.max_accel_mm_s2", acc, machine.max_accel_mm_s2, p, t)
        out += [v] if v else []
    if machine.max_jerk_mm_s3 is not None and traj.n > 1:
        dt = np.diff(t)
        da = np.diff(np.asarray(traj.accel_mm_s2, float))
        ok = dt > TOL.time_s  # repeated time stamps (a stop at a corner) carry no jerk
        jerk = np.zeros_like(dt)
        jerk[ok] = np.abs(da[ok] / dt[ok])
        v = _worst("jerk", "mm/s^3", "machine.max_jerk_mm_s3", jerk, machine.max_jerk_mm_s3, p, t, offset=1)
        out += [v] if v else []
    out += check_points(p, machine, t)
    return out


def _constant(quantity: str, unit: str, key: str, value: float, limit: float | None) -> list[LimitViolation]:
    if limit is None or not exceeds(abs(value), limit):
        return []
    return [LimitViolation(quantity, float(value), float(limit), unit, key)]


def _checked(machine: "MachineSpec") -> tuple[str, ...]:
    out = tuple(label for attr, label in LIMIT_NAMES.items() if getattr(machine, attr) is not None)
    return out + (("hybrid joints",) if getattr(machine, "kinematics", "cartesian") == "hybrid-bonnet" else ())


def check_constants(recipe: "Recipe", machine: "MachineSpec | None" = None) -> list[LimitViolation]:
    """The limits a recipe breaks before it is planned: the commanded forces (``process.force_n`` and
    ``process.force_start_n``, the command before ``process.step_s``) and the current the larger needs
    (campaigns check every run's recipe with it before the first run starts)."""
    machine = machine or recipe.machine
    force = float(recipe.process.force_n)
    start = float(getattr(recipe.process, "force_start_n", 0.0) or 0.0)
    found = _constant("force", "N", "machine.max_force_n", force, machine.max_force_n)
    found += _constant("process.force_start_n", "N", "machine.max_force_n", start, machine.max_force_n)
    if machine.max_current_a is not None and machine.force_constant_n_a:
        found += _constant("current", "A", "machine.max_current_a", max(force, start) / machine.force_constant_n_a,
                           machine.max_current_a)
    return found


def check_limits(plan: "Plan", machine: "MachineSpec | None" = None,
                 extra_points_mm: Sequence[Sequence[float]] | None = None) -> LimitReport:
    """Check a plan against ``machine`` (default: the plan's recipe's ``machine:`` section).

    extra_points_mm : (m, 3) float - further positions a program visits
        (approach and retract moves) checked against the workspace [mm].
    """
    recipe = plan.recipe
    machine = machine or recipe.machine
    found = check_trajectory(plan.trajectory, machine)
    checked = _checked(machine)
    if any(v.key == FINITE_KEY for v in found):  # NaN positions or orientations: nothing else can be checked
        return LimitReport(checked, tuple(found + check_constants(recipe, machine)))
    if getattr(machine, "kinematics", "cartesian") == "hybrid-bonnet":  # seed 004's machine: its joints
        from .kinematics.hybrid import check_hybrid

        found += check_hybrid(plan.trajectory, recipe, machine)
    if getattr(recipe, "robot", None) is not None:  # the arm: reach, joints, clearance
        from .kinematics.reach import check_robot

        found += check_robot(plan.trajectory, recipe, getattr(plan, "surface", None))
        checked += ("robot",)
    found += check_constants(recipe, machine)
    if extra_points_mm is not None:
        found += check_points(extra_points_mm, machine, what="approach/retract")
    return LimitReport(checked, tuple(found))


def enforce_limits(plan: "Plan", machine: "MachineSpec | None" = None,
                   extra_points_mm: Iterable[Sequence[float]] | None = None,
                   outcome: str = "nothing was sent") -> LimitReport:
    """:func:`check_limits`, raising :class:`~finplan.errors.LimitError` (exit 2) on any violation.

    outcome : what the message says was not done (``nothing was sent``, ``nothing was written``).
    """
    pts = None if extra_points_mm is None else list(extra_points_mm)
    report = check_limits(plan, machine, pts)
    if not report.ok:
        raise LimitError(report.message(getattr(plan.recipe, "source", ""), outcome))
    return report


def lift_points_mm(trajectory: "Trajectory", lift_mm: float) -> Any:
    """(2, 3) float - the approach and retract positions of a robot program [mm]: the first and the last
    point moved ``lift_mm`` back along the tool axis (as :func:`finplan.program.robotprog.approach_retract_T`
    does to the poses), in the trajectory's frame; (0, 3) for an empty trajectory."""
    import numpy as np

    if trajectory.n == 0:
        return np.zeros((0, 3))
    p = np.asarray(trajectory.points_mm, float)[[0, -1]]
    w, x, y, z = np.asarray(trajectory.quats_wxyz, float)[[0, -1]].T
    axis = np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=1)  # tool z
    return p - float(lift_mm) * axis


def enforce_trajectory(trajectory: "Trajectory", recipe: "Recipe", program: str | None = None,
                       outcome: str = "nothing was written", what: str = "the program",
                       extra_points_mm: Any = None) -> LimitReport:
    """The gate of a written program: the trajectory (and ``program``'s G-code moves) against ``recipe.machine``.

    extra_points_mm : (m, 3) float - further positions the program visits (a robot program's approach
        and retract, :func:`lift_points_mm`) checked against the workspace [mm].

    Raises :class:`~finplan.errors.LimitError` on any violation; warns
    (:class:`UncheckedLimitsWarning`) when the recipe sets no limit at all.
    """
    from .planning import Plan

    source = getattr(recipe, "source", "")
    report = check_limits(Plan(recipe, None, None, trajectory))  # type: ignore[arg-type]
    found = list(report.violations)
    if program is not None:
        found += check_program(program, recipe.machine)
    if extra_points_mm is not None and not any(v.key == FINITE_KEY for v in found):
        found += check_points(extra_points_mm, recipe.machine, what="approach/retract")
    report = LimitReport(report.checked, tuple(found))
    if not report.ok:
        raise LimitError(report.message(source, outcome))
    if getattr(recipe, "robot", None) is None:  # a robot's own limits were checked
        warn_unchecked(recipe.machine, source, what)
    return report


def check_program(text: str, machine: "MachineSpec") -> list[LimitViolation]:
    """The moves of a G-code text against ``machine``'s feed limit and workspace box.

    Every position a block commands (rapids, the approach and the retract
    included) and every feed; one violation per breached limit, at its worst
    program line (``line``).  Raises :class:`~finplan.errors.InputError` for
    relative (G91) moves when a workspace is set (they cannot be checked).
    """
    import numpy as np

    from .errors import InputError
    from .program.gcode_read import move_arrays  # the one G-code reader's never-refusing view

    mv = move_arrays(text)
    # per recipe key (a box's max and min apart): the quantity, the order the block by block check
    # meets it first (move, then x y z feed), the breaching moves, their values and the limit
    found: dict[str, tuple[str, tuple[int, int], np.ndarray, np.ndarray, float]] = {}
    if machine.workspace_mm is not None and len(mv.line):
        if mv.relative.any():
            line = int(mv.line[np.argmax(mv.relative)])
            raise InputError(f"program line {line}: relative moves (G91) cannot be checked against "
                             f"machine.workspace_mm")
        lo, hi = machine.workspace_mm
        for i, name in enumerate("xyz"):
            v = mv.xyz_mm[:, i]
            above = v > hi[i] + TOL.length_mm
            below = ~above & (v < lo[i] - TOL.length_mm)
            for side, bad, limit in (("max", above, hi[i]), ("min", below, lo[i])):
                at = np.flatnonzero(bad)
                if len(at):
                    found[f"machine.workspace_mm {side} {name}"] = (f"workspace {name}", (int(at[0]), i), at, v[at],
                                                                   float(limit))
    if machine.max_feed_mm_s is not None and len(mv.line):
        feed = mv.feed_mm_s
        at = np.flatnonzero(mv.fed & (feed == feed) & exceeds(feed, machine.max_feed_mm_s))
        if len(at):
            found["machine.max_feed_mm_s"] = ("feed", (int(at[0]), 3), at, feed[at], float(machine.max_feed_mm_s))
    out = []
    for key, (quantity, _, at, values, limit) in sorted(found.items(), key=lambda kv: kv[1][1]):
        k = int(np.argmax(np.abs(values - limit)))  # the first of the worst
        j = int(at[k])
        out.append(LimitViolation(quantity, float(values[k]), limit, "mm/s" if quantity == "feed" else "mm", key,
                                  point_mm=tuple(mv.xyz_mm[j].tolist()), line=int(mv.line[j]), count=len(at)))
    return out
