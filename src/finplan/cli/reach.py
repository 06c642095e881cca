"""``finplan path reach``: IK along the whole path on the recipe's robot."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from ..plots import PATH_FORMATS, PLOT_METAVAR, check_plot_path, plot_help, write_picture
from ._apps import path_app
from ._common import Format, SetList, check_outputs, echo_json, is_stdout, set_option

#: joint trajectory formats of ``-o`` by extension
JOINT_FORMATS = (".csv", ".json")


@path_app.command("reach")
def reach(recipe: Path = typer.Argument(..., metavar="RECIPE", help="Recipe YAML file with a robot: section."),
          sets: SetList = set_option(),
          search_spin: bool = typer.Option(False, "--search-spin",
                                           help="Search the free rotation about the tool axis (and, with "
                                                "robot.base_search_mm, the base position) and report what makes "
                                                "the path reachable."),
          output: Optional[Path] = typer.Option(None, "--output", "-o", metavar="FILE",
                                                help="Joint trajectory to write: .csv (t_s,q1_rad..q6_rad) or "
                                                     ".json; '-' writes the CSV to stdout and prints no report. "
                                                     "Written only when every pose is reachable. Default: none."),
          fmt: Format = typer.Option(Format.text, "--format", help="Report as text or json."),
          plot: Optional[Path] = typer.Option(None, "--plot", metavar=PLOT_METAVAR,
                                              help=plot_help(PATH_FORMATS, "the path coloured by reachability "
                                                                           "and margin"))) -> None:
    """Solve the path on the recipe's robot: reach, joint limits and speeds, singularities, clearance.

    Exit 0 when every pose is reachable, 1 when not.
    """
    from ..errors import InputError, WorkError
    from ..kinematics.reach import reach_report
    from ..planning import plan
    from ..recipe import load_recipe

    to_stdout = is_stdout(output)
    if output is not None and not to_stdout and output.suffix.lower() not in JOINT_FORMATS:
        raise InputError(f"--output {output}: the joint trajectory must be a .csv or .json file, "
                         f"got '{output.suffix or output.name}'")
    plot_kind = check_plot_path(plot, PATH_FORMATS)
    r = load_recipe(recipe, sets)
    from ..fileio import input_files

    check_outputs(("--output", output), ("--plot", plot), inputs=input_files(r))  # before the work
    p = plan(r)
    report = reach_report(p, search=search_spin)
    picture = None
    if plot is not None:
        from ..plots.reach import render_reach

        picture = render_reach(p, report, plot_kind)
    if report.ok and output is not None:
        if to_stdout:
            report.joints.to_csv(sys.stdout)
            sys.stdout.flush()
        elif output.suffix.lower() == ".json":
            report.joints.to_json(output)
        else:
            report.joints.to_csv(output)
    if picture is not None:
        write_picture(plot, picture)  # type: ignore[arg-type]
    if not to_stdout:
        data = report.to_dict()
        if output is not None and report.ok:
            data["out"] = str(output)
        if plot is not None:
            data["plot"] = str(plot)
        if fmt is Format.json:
            echo_json(data)
        else:
            typer.echo(_text(report, r.name))
            if output is not None and report.ok:
                typer.echo(f"joint trajectory -> {output}")
    if not report.ok:
        fu = report.first_unreachable or {}
        where = (f"first at path point {fu['index']} (t {fu['t_s']:.6g} s): {fu['reason']}"
                 if fu else "no pose")
        written = "; the joint trajectory was not written" if output is not None else ""
        raise WorkError(f"{recipe}: {report.n_poses - round(report.reachable_frac * report.n_poses)} of "
                        f"{report.n_poses} poses not reachable on {report.robot}, {where}{written}")


def _text(report, name: str) -> str:  # type: ignore[no-untyped-def]
    rows = report.rows()
    width = max(len(k) for k, _, _, _ in rows)
    lines = [f"{name}: {report.robot}, base at {list(report.base_xyz_mm)} mm, "
             f"{'every pose reachable' if report.ok else 'NOT fully reachable'}"]
    for key, value, unit, legend in rows:
        text = "n/a" if value is None else f"{value:.6g}" if isinstance(value, float) else str(value)
        lines.append(f"{key:<{width}}  {text:>12}  {f'[{unit}]' if unit else '':<6}  {legend}")
    for c in report.branch_changes:
        lines.append(f"  {c['kind']} at path point {c['index']} (t {c['t_s']:.6g} s), joint step "
                     f"{c['jump_rad']:.3g} rad")
    if report.reasons:
        lines.append("unreachable: " + ", ".join(f"{k} {v}" for k, v in report.reasons.items()))
    s = report.search
    if s is not None:
        verdict = "reachable" if s.reachable else f"still not reachable ({s.reachable_frac:.1%})"
        lines.append(f"search ({s.tried} candidates): spin offset {s.spin_offset_deg:g} deg, base "
                     f"{[round(v, 3) for v in s.base_xyz_mm]} mm: {verdict}")
        for setting in s.settings:
            lines.append(f"  --set '{setting}'")
    return "\n".join(lines)
