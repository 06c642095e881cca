"""``finplan path generate`` and ``finplan path stats``."""

from __future__ import annotations

import sys
from enum import Enum
from pathlib import Path
from typing import Optional

import typer

from ..plots import PATH_FORMATS, PLOT_METAVAR, check_plot_path, plot_help, write_picture
from ._apps import path_app
from ._common import Format, SetList, check_outputs, echo_json, is_stdout, lenient_option, set_option, with_lenient


class OutputFormat(str, Enum):
    csv = "csv"
    json = "json"
    gcode = "gcode"


@path_app.command("generate")
def generate(recipe: Path = typer.Argument(..., metavar="RECIPE", help="Recipe YAML file."),
             output: Optional[Path] = typer.Option(None, "--output", "-o", metavar="FILE",
                                                   help="Trajectory or program to write, by extension: .csv, .json, "
                                                        ".parquet, G-code .ngc/.nc/.gcode, robot programs .script "
                                                        "(URScript), .src (KRL), .mod (RAPID); '-' writes it to stdout "
                                                        "and prints no summary. Default: none (summary only)."),
             output_format: Optional[OutputFormat] = typer.Option(
                 None, "--output-format", help="Format of --output whatever its extension "
                                               "(default: by extension; csv for '-')."),
             sets: SetList = set_option(),
             lenient: bool = lenient_option(),
             plot: Optional[Path] = typer.Option(None, "--plot", metavar=PLOT_METAVAR, help=plot_help(PATH_FORMATS)),
             fmt: Format = typer.Option(Format.text, "--format", help="Summary as text or json.")) -> None:
    """Plan the recipe's tool path, timing and orientation; write it to FILE (or stdout)."""
    from ..errors import InputError
    from ..planning import plan
    from ..program import format_writer, writer_for
    from ..recipe import load_recipe

    out = output
    to_stdout = is_stdout(out)
    if to_stdout:
        writer = format_writer((output_format or OutputFormat.csv).value)
    elif out is not None:  # an unknown extension fails before any work
        writer = format_writer(output_format.value) if output_format is not None else writer_for(out)
    elif output_format is not None:
        raise InputError("--output-format: needs --output FILE (or -o - for stdout)")
    plot_kind = check_plot_path(plot, PATH_FORMATS)  # before any work
    from ..trajectory.heap import keep_freed_memory

    keep_freed_memory()  # a one-shot command: freed arrays stay in the heap for the next ones (no page faults)
    r = load_recipe(recipe, with_lenient(sets, lenient))
    from ..fileio import input_files

    check_outputs(("--output", out), ("--plot", plot), inputs=input_files(r))  # before the work (D1, D13)
    p = plan(r)  # the writer passes the machine-limits gate (finplan.limits) before it writes
    # render everything first, then write: a failure leaves no file behind
    if plot is not None:
        from ..plots.path import render_path

        picture = render_path(p, plot_kind)
    if to_stdout:
        writer(p.trajectory, r, sys.stdout)
        sys.stdout.flush()
    elif out is not None:
        writer(p.trajectory, r, out)
    if plot is not None:
        write_picture(plot, picture)
    if to_stdout:  # stdout carries the trajectory: nothing else may go there
        return
    summary = p.summary()
    if out is not None:
        summary["out"] = str(out)
    if plot is not None:
        summary["plot"] = str(plot)
    if fmt is Format.json:
        echo_json(summary)
    else:
        typer.echo(f"{summary['name']}: {summary['pattern']} path, {summary['points']} points, "
                   f"{summary['length_mm']:.3f} mm, {summary['duration_s']:.3f} s, {summary['moves']} moves"
                   + (f" -> {out}" if out is not None else ""))


@path_app.command("stats")
def stats(file: Path = typer.Argument(..., metavar="FILE",
                                      help="Trajectory .csv/.json from path generate, a recipe .yaml, or a "
                                           "G-code program .ngc/.nc/.gcode (timed by its F words, no surface)."),
          sets: SetList = set_option(),
          lenient: bool = lenient_option(),
          footprint: Optional[str] = typer.Option(None, "--footprint", metavar="gaussian|flat",
                                                  help="Removal footprint (default: the tool's)."),
          footprint_mm: Optional[float] = typer.Option(None, "--footprint-mm", metavar="MM",
                                                       help="Gaussian sigma or flat-pad radius, in mm "
                                                            "(default: from the tool's diameter)."),
          fmt: Format = typer.Option(Format.text, "--format", help="text or json.")) -> None:
    """Length, points, turns, cycle time, direction and removal uniformity, coverage (of a trajectory, a
    recipe's plan or a G-code program)."""
    from ..errors import InputError
    from ..metrics import path_stats

    if footprint is not None and footprint not in ("gaussian", "flat"):
        raise InputError(f"--footprint: must be gaussian or flat, got {footprint!r}")
    if footprint_mm is not None and not footprint_mm > 0:
        raise InputError(f"--footprint-mm: must be > 0, got {footprint_mm:g}")
    from ..trajectory.heap import keep_freed_memory

    keep_freed_memory()  # a one-shot command, as path generate
    if file.suffix.lower() in (".yaml", ".yml"):
        from ..planning import plan
        from ..recipe import load_recipe

        r = load_recipe(file, with_lenient(sets, lenient))
        s = path_stats(plan(r).trajectory, r.tool, footprint, footprint_mm)
    elif file.suffix.lower() in (".ngc", ".nc", ".gcode"):
        from ..planning import plan
        from ..recipe import parse_set, recipe_from_dict

        r = recipe_from_dict({"name": file.stem, "path": {"pattern": "program", "file": str(file.resolve())}},
                             source=str(file))
        r = r.with_overrides(dict(parse_set(item) for item in with_lenient(sets, lenient)))
        s = path_stats(plan(r).trajectory, r.tool, footprint, footprint_mm)
    else:
        from ..program import read_trajectory

        s = path_stats(read_trajectory(file), None, footprint, footprint_mm)
    if fmt is Format.json:
        echo_json(s.to_dict())
    else:  # key, value, unit and legend from the library's field table (PathStats.FIELDS)
        rows = s.rows()
        width = max(len(k) for k, _, _, _ in rows)
        for key, value, unit, legend in rows:
            text = "n/a" if value is None else f"{value:.6g}" if isinstance(value, float) else str(value)
            typer.echo(f"{key:<{width}}  {text:>9}  {f'[{unit}]' if unit else '':<4}  {legend}")
    if s.note:
        typer.echo(f"Note: {s.note}", err=True)
