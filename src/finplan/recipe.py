"""Recipes: YAML -> :class:`Recipe` (typed, frozen, strict), with ``--set`` overrides.

>>> r = load_recipe("recipes/die-hilbert.yaml", ["path.order=5"])   # doctest: +SKIP
>>> r.path.order
5

Sections ``tool``, ``path``, ``motion`` and ``output`` are defined here;
``process`` lives in :mod:`finplan.sim.spec`, ``machine`` and ``experiment``
in :mod:`finplan.campaign.spec`.  Relative paths inside a recipe resolve
against the recipe's folder; relative paths given with ``--set`` against the
working directory.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Literal, Mapping

import yaml

from .campaign.spec import ExperimentSpec, MachineSpec
from .errors import RecipeError
from .fileio import MAX_SPEC_BYTES, read_text
from .robots.spec import RobotSpec, resolve_robot_model
from .sim.spec import ProcessSpec
from .specs import BuildContext, RegistryNames, SpecIssue, build, json_schema, spec_field, to_plain
from .tolerances import TOL
from .yamlio import load_yaml

SCHEMA_VERSION = 1

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class ToolSpec:
    """The finishing tool."""

    diameter_mm: float = spec_field(4.0, gt=0, doc="tool (contact) diameter [mm]")
    contact_angle_deg: float = spec_field(0.0, ge=-89, le=89, doc="contact/lead angle: tilt about the tool y axis [deg]")
    tilt_angle_deg: float = spec_field(0.0, ge=-89, le=89, doc="tilt about the travel direction [deg]")
    length_mm: float = spec_field(100.0, gt=0, doc="tool length from flange to contact point [mm]")
    footprint: Literal["gaussian", "flat"] = spec_field("gaussian", doc="removal footprint model")
    footprint_sigma_mm: float | None = spec_field(None, gt=0, doc="Gaussian footprint sigma [mm] (default: diameter/4)")


@dataclass(frozen=True)
class RegionSpec:
    """Where on the surface the path goes (default: the whole surface)."""

    uv: tuple[Vec2, Vec2] | None = spec_field(None, doc="(u, v) window [[u0, v0], [u1, v1]] on a parametric surface")
    box_mm: tuple[Vec2, Vec2] | None = spec_field(None, doc="xy box [[x0, y0], [x1, y1]] projected onto the surface [mm]")
    polygon_mm: tuple[Vec2, ...] | None = spec_field(None, min_len=3, doc="xy polygon projected onto the surface [mm]")
    direction: Vec3 = spec_field((0.0, 0.0, -1.0), doc="projection direction for box/polygon regions")

    def check(self) -> list[SpecIssue]:
        out = []
        given = [k for k in ("uv", "box_mm", "polygon_mm") if getattr(self, k) is not None]
        if len(given) > 1:
            out.append(SpecIssue(given[1], f"give one of uv, box_mm, polygon_mm, not {' and '.join(given)}"))
        if self.uv is not None:
            (u0, v0), (u1, v1) = self.uv
            if not (u0 < u1 and v0 < v1):
                out.append(SpecIssue("uv", f"must be [[u0, v0], [u1, v1]] with u0 < u1 and v0 < v1, got {self.uv}"))
        if self.box_mm is not None:
            (x0, y0), (x1, y1) = self.box_mm
            if not (x0 < x1 and y0 < y1):
                out.append(SpecIssue("box_mm", f"must be [[x0, y0], [x1, y1]] with x0 < x1 and y0 < y1, got {self.box_mm}"))
        if sum(c * c for c in self.direction) < TOL.direction_norm ** 2:
            out.append(SpecIssue("direction", "must be a non-zero vector"))
        return out


@dataclass(frozen=True)
class PathSpec:
    """The tool path pattern and its parameters."""

    pattern: str = spec_field("zigzag", choices=RegistryNames("pattern", "finplan.toolpaths:PATTERNS"),
                              doc="path pattern (the names of finplan.toolpaths.PATTERNS)")
    order: int = spec_field(4, ge=1, le=12, doc="Hilbert order n (4^n cells)")
    stepover_mm: float | None = spec_field(None, gt=0, doc="distance between zigzag passes [mm]")
    scallop_mm: float | None = spec_field(None, gt=0, doc="scallop height that sets the stepover for the tool radius [mm]")
    angle_deg: float = spec_field(0.0, doc="direction of the zigzag passes from the u (or x) axis [deg]")
    margin_mm: float = spec_field(0.0, ge=0, doc="margin kept free at the region's edges [mm]")
    spacing: Literal["uv", "surface"] = spec_field(
        "surface", doc="surface: zigzag passes and Hilbert cells at equal distances on the part (an "
                       "arc-length reparametrisation of the region); uv: at equal steps of the region's "
                       "chart (u, v of the surface; x, y of a box, polygon or mesh)")
    region: RegionSpec = spec_field(RegionSpec())
    chord_tol_mm: float = spec_field(TOL.chord_mm, gt=0, doc="chord error tolerance when spacing points [mm]")
    max_spacing_mm: float | None = spec_field(None, gt=0, doc="largest distance between path points [mm]")
    points_mm: tuple[Vec3, ...] | None = spec_field(None, doc="taught tool-centre points for the nurbs pattern [mm]")
    quats_wxyz: tuple[tuple[float, float, float, float], ...] | None = spec_field(
        None, doc="taught orientations (w, x, y, z), one per taught point")
    degree: int = spec_field(3, ge=1, le=5, doc="degree of the nurbs interpolation")
    normal: Literal["vertex", "face"] = spec_field("vertex", doc="mesh normal at the hit: interpolated vertex or face normal")
    knots: Literal["uniform", "chord", "centripetal"] = spec_field(
        "uniform", doc="nurbs parameters: uniform (seed 002 eq. 3 open uniform knots), chord or centripetal")
    project: bool = spec_field(True, doc="nurbs: project the curve onto the surface along region.direction "
                                         "(false: the taught points are the contact points)")
    spin: Literal["minimal", "fixed", "travel"] = spec_field(
        "minimal", doc="the tool frame's turn about the tool axis: minimal (a rotation-minimising frame carried "
                       "along the path, no twist about the axis and no step at corners; starts as travel), "
                       "fixed (x along path.spin_ref projected normal to the tool axis), travel (x along the "
                       "direction of travel); taught path.quats_wxyz rule where given")
    spin_ref: Vec3 | None = spec_field(None, doc="the direction path.spin: fixed keeps the tool x axis along "
                                                 "(workpiece frame; any length)")
    file: Path | None = spec_field(None, doc="the program pattern's G-code program (.ngc, .nc, .gcode), relative "
                                             "to the recipe's folder")
    lenient: bool = spec_field(False, doc="program pattern: skip, with a warning, the words that cannot change the "
                                          "path (T, M6, coolant, pauses, G40/G49/G80/G54) instead of refusing them")


@dataclass(frozen=True)
class MotionSpec:
    """Timing along the path."""

    feed_mm_s: float = spec_field(25.0, gt=0, doc="programmed feed [mm/s]")
    accel_mm_s2: float = spec_field(500.0, gt=0, doc="path acceleration limit [mm/s^2]")
    jerk_mm_s3: float = spec_field(5000.0, gt=0, doc="path jerk limit [mm/s^3]")
    profile: Literal["trapezoid", "scurve", "jerk"] = spec_field(
        "trapezoid", doc="trapezoid | scurve (seed 002 eq. 6-12) | jerk (time-optimal seven-phase)")
    corner: Literal["stop", "blend"] = spec_field("stop", doc="stop at polyline corners or blend through them")
    sample_hz: float | None = spec_field(None, gt=0, doc="sample the trajectory at this rate [Hz]")
    sample_mm: float | None = spec_field(None, gt=0, doc="sample the trajectory at this spacing [mm]")
    max_ang_speed_deg_s: float | None = spec_field(
        None, gt=0, doc="largest angular speed of the tool frame [deg/s]: the path slows where the frame "
                        "turns faster, corners turn in place at a stop (unset: 90 where the orientation is "
                        "executed, i.e. a robot:, five-axis output or a hybrid machine; unlimited otherwise)")
    replan: bool = spec_field(False, doc="program pattern: re-plan the program's path with these limits (false: "
                                         "timed by the program's own F words)")
    max_ang_accel_deg_s2: float | None = spec_field(
        None, gt=0, doc="largest angular acceleration of the tool frame [deg/s^2] (unset: 360 where the "
                        "orientation is executed, unlimited otherwise)")


@dataclass(frozen=True)
class OutputSpec:
    """Program output options."""

    safe_height_mm: float = spec_field(10.0, gt=0, doc="G0 approach/retract height above the path's top [mm]")
    five_axis: bool = spec_field(False, doc="write A/B rotary axes from the tool axis (G93 inverse-time feed)")
    decimals: int = spec_field(4, ge=1, le=9, doc="decimals in written coordinates")
    dialect: Literal["linuxcnc", "grbl"] = spec_field(
        "linuxcnc", doc="G-code dialect: linuxcnc (% delimiters, G61.1/G64 path modes, A/B axes) or grbl "
                        "(no %, XYZ only, G4 P0 stops, lines under 80 characters)")
    plunge_feed_mm_s: float = spec_field(5.0, gt=0, doc="feed of the approach from the safe height to the "
                                                        "first point [mm/s] (never above the programmed feed)")


@dataclass(frozen=True)
class Recipe:
    """A validated finplan recipe."""

    surface: Path | None = spec_field(None, doc="surface file (geomdl JSON, YAML spec, STL/PLY/OBJ/OFF); required "
                                                "except for path.pattern: program")
    recipe: int = spec_field(SCHEMA_VERSION, ge=1, doc="recipe schema version")
    name: str = spec_field("recipe", doc="name of the job")
    seed: int = spec_field(0, ge=0, doc="seed of every random draw")
    tool: ToolSpec = spec_field(ToolSpec())
    path: PathSpec = spec_field(PathSpec())
    motion: MotionSpec = spec_field(MotionSpec())
    process: ProcessSpec = spec_field(ProcessSpec())
    machine: MachineSpec = spec_field(MachineSpec())
    output: OutputSpec = spec_field(OutputSpec())
    experiment: ExperimentSpec | None = spec_field(None)
    robot: RobotSpec | None = spec_field(None, doc="the robot arm that follows the path (finplan.robots)")
    # where it came from: not part of the schema
    source: str = dataclasses.field(default="<recipe>", metadata={"internal": True}, compare=False)
    base_dir: Path = dataclasses.field(default=Path("."), metadata={"internal": True}, compare=False)
    raw: Mapping[str, Any] = dataclasses.field(default_factory=dict, metadata={"internal": True},
                                               compare=False, repr=False)

    def check(self) -> list[SpecIssue]:
        """Cross-section feasibility known before planning (each section checked its own keys)."""
        if self.recipe != SCHEMA_VERSION:
            return [SpecIssue("recipe", f"schema version {self.recipe} is not supported (this finplan reads {SCHEMA_VERSION})")]
        out = []
        path, tool, motion = self.path, self.tool, self.motion
        if self.surface is None and path.pattern != "program":
            out.append(SpecIssue("surface", "missing required key (only path.pattern: program may go without a surface)"))
        if path.pattern == "program" and path.file is None:
            out.append(SpecIssue("path.file", "the program pattern needs a G-code program (path.file), none given"))
        if path.pattern == "program" and getattr(self.machine, "kinematics", "cartesian") != "cartesian":
            out.append(SpecIssue("path.pattern", f"a program path is read as contact points and A/B tool axes: "
                                                 f"machine.kinematics {self.machine.kinematics}'s programs carry "
                                                 f"its own axes (the bonnet centre and head joints), not read back"))
        if path.stepover_mm is not None and path.scallop_mm is not None:
            out.append(SpecIssue("path.scallop_mm", "give one of path.stepover_mm and path.scallop_mm, not both"))
        so = path.stepover_mm
        if so is not None and so > tool.diameter_mm:
            out.append(SpecIssue("path.stepover_mm", f"must not exceed tool.diameter_mm {tool.diameter_mm:g}, got {so:g}"))
        r = 0.5 * tool.diameter_mm
        if path.scallop_mm is not None and path.scallop_mm >= r:
            out.append(SpecIssue("path.scallop_mm", f"must be below the tool radius {r:g} mm "
                                                    f"(tool.diameter_mm {tool.diameter_mm:g}), got {path.scallop_mm:g}"))
        if path.spin == "fixed" and path.spin_ref is None:
            out.append(SpecIssue("path.spin_ref", "path.spin: fixed needs the direction x is kept along, none given"))
        elif path.spin_ref is not None and math.sqrt(sum(c * c for c in path.spin_ref)) <= TOL.direction_norm:
            out.append(SpecIssue("path.spin_ref", f"must have non-zero length, got {list(path.spin_ref)}"))
        if motion.sample_hz is not None and motion.sample_mm is not None:
            out.append(SpecIssue("motion.sample_mm", "give one of motion.sample_hz and motion.sample_mm, not both"))
        if path.pattern == "nurbs":
            pts = path.points_mm
            if not pts:
                out.append(SpecIssue("path.points_mm", "the nurbs pattern needs taught points, none given"))
            elif len(pts) < path.degree + 1:
                out.append(SpecIssue("path.points_mm", f"a degree-{path.degree} curve (path.degree) needs at least "
                                                       f"{path.degree + 1} taught points, got {len(pts)}"))
            elif path.quats_wxyz is not None and len(path.quats_wxyz) != len(pts):
                out.append(SpecIssue("path.quats_wxyz", f"needs one orientation per taught point: {len(pts)} "
                                                        f"points, {len(path.quats_wxyz)} orientations"))
        return out

    def to_dict(self) -> dict[str, Any]:
        """Plain data of the resolved recipe (paths absolute)."""
        return to_plain(self)

    def to_yaml(self) -> str:
        data = self.to_dict()
        # libyaml's emitter writes PyYAML's bytes (about 3x faster) when every string is printable text of
        # the basic plane (newlines allowed); anything else goes through the pure-Python emitter
        dumper = getattr(yaml, "CSafeDumper", None)
        if dumper is not None and _plain_strings(data):
            return yaml.dump(data, Dumper=dumper, sort_keys=False, allow_unicode=True)
        return yaml.safe_dump(data, sort_keys=False, allow_unicode=True)

    def with_overrides(self, overrides: Mapping[str, Any]) -> "Recipe":
        """A new recipe with dotted keys set to values (as campaigns do); validated like the file."""
        raw = copy.deepcopy(dict(self.raw))
        for key, value in overrides.items():
            _set_dotted(raw, key, value, self.source)
        ctx = BuildContext(source=self.source, base_dir=self.base_dir, override_keys=frozenset(overrides))
        return _finish(raw, ctx)


def _plain_strings(data: Any) -> bool:
    """True if every string (key or value) in ``data`` is printable text of the basic multilingual plane,
    newlines allowed: where libyaml's emitter and PyYAML's agree byte for byte (tests/test_perf_sim.py)."""
    if isinstance(data, str):
        return data.replace("\n", "").isprintable() and (not data or max(data) <= "\uffff")
    if isinstance(data, dict):
        return all(_plain_strings(k) and _plain_strings(v) for k, v in data.items())
    if isinstance(data, (list, tuple)):
        return all(_plain_strings(v) for v in data)
    return True


def _set_dotted(raw: dict[str, Any], key: str, value: Any, source: str) -> None:
    parts = [p for p in key.strip().split(".")]
    if not parts or any(not p for p in parts):
        raise RecipeError(f"{source}: --set {key!r}: key must be dotted names like path.order")
    node = raw
    for i, part in enumerate(parts[:-1]):
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        if not isinstance(child, dict):
            raise RecipeError(f"{source}: --set {key}: '{'.'.join(parts[:i + 1])}' is not a section")
        node = child
    node[parts[-1]] = value


def parse_set(item: str) -> tuple[str, Any]:
    """Parse one ``dotted.key=value`` (value read as YAML, with the bounds of every finplan YAML)."""
    if "=" not in item:
        raise RecipeError(f"--set {item!r}: expected dotted.key=value")
    key, text = item.split("=", 1)
    key = key.strip()
    if not text.strip():
        return key, None
    try:
        value = load_yaml(text, f"--set {key}", show_line=False).data
    except RecipeError as exc:
        raise RecipeError(str(exc).replace(": not valid YAML (", ": value is not valid YAML (", 1)) from None
    return key, value


def _lines(root: yaml.Node) -> dict[tuple[str, ...], int]:
    """Key path -> 1-based line of every key and list item, aliases not followed.

    A path inside an aliased node gets no line of its own; messages then show
    the line of the nearest key above it (where the alias is used).
    """
    out: dict[tuple[str, ...], int] = {}
    seen: set[int] = set()
    stack: list[tuple[yaml.Node, tuple[str, ...]]] = [(root, ())]
    while stack:
        node, path = stack.pop()
        if id(node) in seen:
            continue
        seen.add(id(node))
        children = []
        if isinstance(node, yaml.MappingNode):
            for key_node, value_node in node.value:
                p = path + (str(key_node.value),)
                out[p] = key_node.start_mark.line + 1
                children.append((value_node, p))
        elif isinstance(node, yaml.SequenceNode):
            for i, item in enumerate(node.value):
                p = path + (str(i),)
                out[p] = item.start_mark.line + 1
                children.append((item, p))
        stack.extend(reversed(children))  # document order: an anchor is met before its aliases
    return out


def load_yaml_mapping(path: str | os.PathLike[str], what: str = "recipe") -> tuple[dict[str, Any], dict]:
    """Read a YAML file that must hold one mapping; return it and its key-path -> line map.

    Alias bombs, recursive anchors and documents beyond :mod:`finplan.yamlio`'s
    bounds are refused with one line (RecipeError).
    """
    text = read_text(path, what, max_bytes=MAX_SPEC_BYTES)
    doc = load_yaml(text, str(path))
    data = doc.data
    if not isinstance(data, dict):
        kind = "empty" if data is None else f"a {type(data).__name__}"
        raise RecipeError(f"{path}: a {what} must be a YAML mapping of keys to values, this document is {kind}")
    return data, (_lines(doc.node) if doc.node is not None else {})


def load_recipe(path: str | os.PathLike[str], overrides: Iterable[str] = ()) -> Recipe:
    """Load and validate a recipe file, applying ``--set`` style overrides (``key=value`` strings)."""
    p = Path(path)
    raw, lines = load_yaml_mapping(p, "recipe")
    keys = []
    for item in overrides:
        key, value = parse_set(item)
        _set_dotted(raw, key, value, str(p))
        keys.append(key)
    ctx = BuildContext(source=str(p), base_dir=p.resolve().parent, lines=lines,
                       cwd_keys=frozenset(keys), override_keys=frozenset(keys))
    return _finish(raw, ctx)


def recipe_from_dict(data: Mapping[str, Any], base_dir: str | os.PathLike[str] = ".",
                     source: str = "<recipe>") -> Recipe:
    """Validate a recipe given as plain data (paths relative to ``base_dir``)."""
    ctx = BuildContext(source=source, base_dir=Path(base_dir).resolve())
    return _finish(copy.deepcopy(dict(data)), ctx)


def _finish(raw: dict[str, Any], ctx: BuildContext) -> Recipe:
    recipe = build(Recipe, raw, ctx)
    # make every path in the kept raw data absolute, so later overrides (campaign levels) keep meaning
    resolved_raw = copy.deepcopy(raw)
    if recipe.surface is not None:
        resolved_raw["surface"] = str(recipe.surface)
    if recipe.path.file is not None:
        resolved_raw.setdefault("path", {})["file"] = str(recipe.path.file)
    if recipe.robot is not None:  # a .urdf model resolves like a path and must exist
        model = resolve_robot_model(recipe.robot.model, ctx)
        recipe = dataclasses.replace(recipe, robot=dataclasses.replace(recipe.robot, model=model))
        resolved_raw["robot"]["model"] = model
    return dataclasses.replace(recipe, source=ctx.source, base_dir=ctx.base_dir, raw=resolved_raw)


def recipe_schema() -> dict[str, Any]:
    """The JSON Schema of a recipe."""
    out = json_schema(Recipe, title="finplan recipe")
    # surface is required except for a program path (Recipe.check)
    out["if"] = {"required": ["path"], "properties": {"path": {"required": ["pattern"],
                                                               "properties": {"pattern": {"const": "program"}}}}}
    out["then"] = {"properties": {"path": {"required": ["file"]}}}
    out["else"] = {"required": ["surface"]}
    return out


def recipe_schema_json() -> str:
    from .jsonio import json_text

    return json_text(recipe_schema(), indent=2)
