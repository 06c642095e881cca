"""``finplan taguchi design`` and ``finplan taguchi analyze`` (``taguchi run`` lives in the campaign commands)."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import List, Optional

import typer

from ..plots import ANALYSIS_FORMATS, ANALYSIS_VIEWS, PLOT_METAVAR, check_plot_path, plot_help, write_picture
from ._apps import taguchi_app
from ._common import check_outputs, is_stdout


class OutFormat(str, Enum):
    text = "text"
    json = "json"
    csv = "csv"


class Goal(str, Enum):
    smaller = "smaller"
    larger = "larger"
    nominal = "nominal"
    nominal_var = "nominal-var"


class On(str, Enum):
    sn = "sn"
    means = "means"
    raw = "raw"


@taguchi_app.command("design")
def design(
    factors_file: Path = typer.Argument(..., metavar="FACTORS",
                                        help="Factors file (.yaml): factors and their levels (or a recipe with an "
                                             "experiment: section)."),
    array: Optional[str] = typer.Option(None, "--array", "-a", metavar="ARRAY",
                                        help="Orthogonal array: L4 L8 L9 L12 L16 L16b (4^5) L18 L25 L27 L36 "
                                             "(default: the file's, else the smallest that fits)."),
    output: Optional[Path] = typer.Option(None, "--output", "-o", metavar="FILE",
                                          help="Run sheet to write: CSV, or .html (printable on A4); '-' is stdout "
                                               "(default: stdout)."),
    seed: Optional[int] = typer.Option(None, "--seed", min=0, metavar="N",
                                       help="Seed of the run-order shuffle (default: the file's, else 0)."),
    replicates: Optional[int] = typer.Option(None, "--replicates", "-r", min=1, metavar="N",
                                             help="Observations per run (default: the file's, else 1)."),
    no_randomize: bool = typer.Option(False, "--no-randomize", help="Keep the run order equal to the run number."),
) -> None:
    """Write a run sheet from an orthogonal array, with empty response columns for the operator."""
    from ..doe.design import load_factor_file
    from ..fileio import write_text_atomic

    check_outputs(("--output", output), inputs=[("the factors file", factors_file)])  # before the work
    spec = load_factor_file(factors_file)
    d = spec.design(array, seed=seed, replicates=replicates, randomize=False if no_randomize else None)
    if output is not None and not is_stdout(output) and output.suffix.lower() in (".html", ".htm"):
        from ..campaign.measured import responses_of
        from ..doe.sheet import run_sheet_html

        resp = responses_of(spec) if spec.source == "measured" or spec.measure else ()
        write_text_atomic(output, run_sheet_html(d, title=f"Run sheet: {factors_file.stem}", measure=resp,
                                                 notes=[f"from {factors_file}"]))
        typer.echo(d.describe())
        typer.echo(f"wrote {output} (printable run sheet, A4)")
        return
    sheet = d.to_csv()
    if output is None or is_stdout(output):
        typer.echo(sheet, nl=False)
        if d.noise_array is not None:
            typer.echo("outer array (noise conditions):\n" + d.outer_to_pandas().to_csv(index=False), err=True)
        return
    noise_path = output.with_name(output.stem + ".noise.csv")
    if d.noise_array is not None:
        check_outputs(("--output (its noise conditions)", noise_path), inputs=[("the factors file", factors_file)])
        write_text_atomic(noise_path, d.outer_to_pandas().to_csv(index=False, lineterminator="\n"))
    write_text_atomic(output, sheet)
    typer.echo(d.describe())
    typer.echo(f"wrote {output}" + (f" and {noise_path} (noise conditions)" if d.noise_array is not None else ""))


@taguchi_app.command("analyze")
def analyze(
    results: Path = typer.Argument(..., metavar="RESULTS", help="Results table (.csv): run, factors, responses."),
    response: List[str] = typer.Option(..., "--response", "-y", metavar="COL",
                                       help="Response column (repeatable; several are replicates of one run; "
                                            "patterns like 'ra_um_*' allowed)."),
    goal: Goal = typer.Option(..., "--goal", "-g", help="S/N goal."),
    factors: Optional[str] = typer.Option(None, "--factors", "-f", metavar="NAMES",
                                          help="Factors to analyse, comma-separated, with interactions as A*B "
                                               "(default: every other column)."),
    on: On = typer.Option(On.sn, "--on", help="Analyse one S/N per run, one mean per run, or every observation."),
    pool: str = typer.Option("none", "--pool", metavar="POOL",
                             help="Terms pooled into the error: none, auto, or NAME,NAME."),
    alpha: float = typer.Option(0.05, "--alpha", metavar="P", help="Significance level (auto pooling, intervals)."),
    allow_missing: bool = typer.Option(False, "--allow-missing",
                                       help="Analyse with missing responses (OLS fallback, with a warning)."),
    confirm: List[str] = typer.Option([], "--confirm", metavar="VALUE",
                                      help="Confirmation-run results at the optimum (repeatable or comma-separated; "
                                           "default: none)."),
    array: Optional[str] = typer.Option(None, "--array", "-a", metavar="ARRAY",
                                        help="Check the table against this array (default: no check)."),
    fmt: OutFormat = typer.Option(OutFormat.text, "--format", help="Output format."),
    output: Optional[Path] = typer.Option(None, "--output", "-o", metavar="FILE",
                                          help="Write the report here; '-' is stdout (default: stdout)."),
    plot: Optional[Path] = typer.Option(None, "--plot", metavar=PLOT_METAVAR,
                                        help=plot_help(ANALYSIS_FORMATS, ANALYSIS_VIEWS)),
) -> None:
    """S/N ratios, response tables, ANOVA with percent contribution, optimum and prediction."""

    from ..doe.analysis import analyze as run_analysis
    from ..doe.analysis import read_results
    from ..errors import DataError
    from ..fileio import write_text_atomic

    check_plot_path(plot, ANALYSIS_FORMATS)  # before any work
    check_outputs(("--output", output), ("--plot", plot), inputs=[("the results table", results)])
    values: list[float] = []
    for item in confirm:
        for part in item.split(","):
            if part.strip():
                try:
                    values.append(float(part))
                except ValueError:
                    raise DataError(f"--confirm: '{part.strip()}' is not a number") from None
    table = read_results(results)
    a = run_analysis(table, list(response), goal.value, factors=factors, on=on.value, pool=pool, alpha=alpha,
                     allow_missing=allow_missing, confirm=values or None, array=array)
    if fmt is OutFormat.json:
        from ..jsonio import json_text

        text = json_text(a.to_dict(), indent=2, newline=True)
    elif fmt is OutFormat.csv:
        text = a.to_csv()
    else:
        text = a.to_text()
    if fmt is not OutFormat.text:
        for note in a.notes:
            if note.startswith("warning: "):
                typer.echo("Warning: " + note[len("warning: "):], err=True)
    picture = None
    if plot is not None:  # drawn before anything is written
        from ..doe.plots import analysis_png

        picture = analysis_png(a)
    if output is None or is_stdout(output):
        typer.echo(text, nl=False)
    else:
        write_text_atomic(output, text)
        typer.echo(f"wrote {output}", err=True)
    if picture is not None:
        write_picture(plot, picture)
        typer.echo(f"wrote {plot}", err=True)
