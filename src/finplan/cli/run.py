"""``finplan run RECIPE --backend NAME [-o DIR] [--set k=v]... [--dry-run] [--execute] [--port P] [--host H] [--plot FILE]``."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable, Optional

import typer

from ..plots import PLOT_METAVAR, RUN_FORMATS, RUN_VIEWS, check_plot_path, plot_help
from ._apps import root
from ._common import Format, SetList, echo_json, lenient_option, no_stdout, set_option, with_lenient


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return "n/a" if math.isnan(v) else f"{v:.6g}"
    return str(v)


def program_comment(backend: str) -> "Callable[[str], str] | None":
    """The backend's ``comment(text) -> line`` when its dry-run preview is a program, else None."""
    from ..campaign.single import resolve_backend

    fn = getattr(resolve_backend(backend), "comment", None)
    return fn if callable(fn) else None


def dry_run_text(preview: str, notes: list[str], comment: "Callable[[str], str] | None") -> str:
    """What ``run --dry-run`` prints: the notes, then what would be sent.

    When the preview is a program (the backend says how it writes a comment),
    the notes become comment lines inside it, after a leading ``%`` line, so the
    output is itself a valid program (``finplan run ... --dry-run > job.ngc``).
    Otherwise they are ``#`` lines above the preview.
    """
    body = preview if preview.endswith("\n") else preview + "\n"
    if comment is None:
        return "".join(f"# {n}\n" for n in notes) + "# would send:\n" + body
    lines = body.splitlines(keepends=True)
    at = 1 if lines and lines[0].strip() == "%" else 0  # nothing may precede the opening %
    head = "".join(comment(n) + "\n" for n in [*notes, "the program that would be sent follows"])
    return "".join(lines[:at]) + head + "".join(lines[at:])


@root.command("run")
def run(recipe: Path = typer.Argument(..., metavar="RECIPE", help="Recipe YAML file."),
        backend: str = typer.Option("sim", "--backend", "-b", metavar="NAME",
                                    help="Backend name (see: finplan backends list)."),
        output: Optional[Path] = typer.Option(None, "--output", "-o", metavar="DIR",
                                              help="Run folder: recipe.resolved.yaml, summary.json, trace.csv, logs "
                                                   "(default: none, the summary is printed)."),
        sets: SetList = set_option(),
        lenient: bool = lenient_option(),
        dry_run: bool = typer.Option(False, "--dry-run", help="Plan, check the limits, print what would be sent; "
                                                              "nothing runs, nothing is written."),
        execute: bool = typer.Option(False, "--execute", help="Allow a backend that moves real hardware to act."),
        port: Optional[str] = typer.Option(None, "--port", metavar="PORT",
                                           help="Serial device or tcp://host:port to stream to (default: none)."),
        host: Optional[str] = typer.Option(None, "--host", metavar="HOST",
                                           help="Robot controller to send the program to (ur backend: HOST or "
                                                "HOST:PORT, its script port 30002; default: none)."),
        plot: Optional[Path] = typer.Option(None, "--plot", metavar=PLOT_METAVAR,
                                            help=plot_help(RUN_FORMATS, RUN_VIEWS)),
        timeout_s: Optional[float] = typer.Option(None, "--timeout-s", min=0.001, metavar="SECONDS",
                                                  help="Give up after this many seconds (default: no limit)."),
        fmt: Format = typer.Option(Format.text, "--format", help="text or json (the summary).")) -> None:
    """One run of RECIPE on a backend (default: the simulated cell)."""
    from ..campaign.single import dry_run as plan_only
    from ..campaign.single import run_recipe
    from ..errors import InputError
    from ..recipe import load_recipe

    check_plot_path(plot, RUN_FORMATS)  # before any work
    from ..trajectory.heap import keep_freed_memory

    keep_freed_memory()  # a one-shot command: freed arrays stay in the heap for the next ones (no page faults)
    no_stdout(output, "a run folder")
    if host is not None and port is not None:
        raise InputError("--host and --port name the same thing (where to send): give one")
    port = host if host is not None else port  # the controller's address travels as RunOptions.port
    r = load_recipe(recipe, with_lenient(sets, lenient))
    if output is not None or plot is not None:  # before the work: a run folder that cannot be one (D8, D13)
        from ..fileio import check_output_dir, input_files
        from ._common import check_outputs

        if output is not None:
            check_output_dir(output, "run folder", input_files(r))
        check_outputs(("--plot", plot), inputs=input_files(r))
    if dry_run:
        d = plan_only(r, backend, port=port)
        tr = d.plan.trajectory
        if fmt is Format.json:
            echo_json({"backend": d.backend, "moves_hardware": d.moves_hardware, "points": tr.n,
                       "length_mm": tr.length_mm, "duration_s": tr.duration_s, "limits": d.limits.to_dict(),
                       "would_send": d.preview})
            return
        notes = [f"dry run of {recipe} on backend {d.backend}: {tr.n} points, {tr.length_mm:.6g} mm, "
                 f"{tr.duration_s:.6g} s; {d.limits.message()}"]
        if d.moves_hardware and not execute:
            notes.append("this backend moves real hardware: the real run needs --execute")
        typer.echo(dry_run_text(d.preview, notes, program_comment(d.backend)), nl=False)
        return
    out = run_recipe(r, backend, output, execute=execute, port=port, plot=plot, timeout_s=timeout_s)
    if fmt is Format.json:
        echo_json({k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in out.result.summary.items()})
        return
    width = max((len(k) for k in out.result.summary), default=0)
    for k, v in out.result.summary.items():
        typer.echo(f"{k.ljust(width)}  {_fmt(v)}")
    if output is not None:
        typer.echo(f"wrote {', '.join(sorted(k for k in out.files if k != 'plot'))} in {output}"
                   + (" (the earlier run there replaced whole)" if out.replaced else ""), err=True)
    if plot is not None:
        typer.echo(f"wrote {plot}", err=True)
