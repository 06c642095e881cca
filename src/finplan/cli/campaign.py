"""``finplan taguchi run RECIPE --backend sim -o DIR``: a whole designed experiment, resumable."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Optional

import typer

from ._apps import stdout_is_terminal, taguchi_app
from ._common import SetList, no_stdout, set_option


class Executor(str, Enum):
    local = "local"
    dask = "dask"


class _Progress:
    """A rich progress bar on a terminal; one line per run when piped."""

    def __init__(self, tty: bool) -> None:
        self.tty = tty
        self.bar = None
        self.task = None
        self.n = 0  # runs finished (done, failed or timed out), those done before included

    def __enter__(self) -> "_Progress":
        if self.tty:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self.bar = Progress(TextColumn("[bold]taguchi run"), BarColumn(), MofNCompleteColumn(),
                                TimeElapsedColumn(), TextColumn("{task.description}"))
            self.bar.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.__exit__(*exc)

    def __call__(self, ev) -> None:  # a finplan.campaign.runner.ProgressEvent
        self.n += 1
        if self.bar is not None:
            if self.task is None:
                self.task = self.bar.add_task("", total=ev.total)
            note = f"run {ev.key} {ev.status}" + (" (done before)" if ev.skipped else "")
            self.bar.update(self.task, completed=self.n, description=note)
            if ev.status != "done":
                self.bar.console.print(f"run {ev.key}: {ev.status}: {ev.error}")
            return
        if ev.skipped:
            return
        wall = f" {ev.wall_s:.3f} s" if ev.wall_s is not None else ""
        err = f": {ev.error}" if ev.error else ""
        typer.echo(f"[{self.n}/{ev.total}] run {ev.key} {ev.status}{wall}{err}")


@taguchi_app.command("run")
def run(recipe: Path = typer.Argument(..., metavar="RECIPE", help="Recipe YAML file with an experiment: section."),
        backend: str = typer.Option("sim", "--backend", "-b", metavar="NAME",
                                    help="Backend name (see: finplan backends list)."),
        output: Path = typer.Option(..., "--output", "-o", metavar="DIR",
                                    help="Campaign folder: campaign.sqlite, results.csv, runs.csv, runs/<run>/."),
        jobs: int = typer.Option(1, "--jobs", "-j", min=1, metavar="N", help="Runs in parallel (worker processes)."),
        executor: Executor = typer.Option(Executor.local, "--executor", help="local process pool, or a Dask cluster."),
        scheduler: Optional[str] = typer.Option(None, "--scheduler", metavar="ADDR",
                                                help="Dask scheduler address, e.g. tcp://host:8786 "
                                                     "(default with --executor dask: a LocalCluster of --jobs workers)."),
        restart: bool = typer.Option(False, "--restart", help="Discard the runs stored in DIR and start over."),
        analyze: bool = typer.Option(False, "--analyze", help="Then analyse results.csv (taguchi analyze)."),
        sets: SetList = set_option(),
        timeout_s: Optional[float] = typer.Option(None, "--timeout-s", min=0.001, metavar="SECONDS",
                                                  help="Stop a run after this many seconds of running (recorded "
                                                       "as timeout); a worker's start-up and imports are not counted "
                                                       "(default: no limit)."),
        execute: bool = typer.Option(False, "--execute", help="Allow a backend that moves real hardware to act."),
        port: Optional[str] = typer.Option(None, "--port", metavar="PORT",
                                           help="Serial device or tcp://host:port (streaming backends; default: none)."),
        no_run_files: bool = typer.Option(False, "--no-run-files", help="Keep only the store and the tables, "
                                                                         "not each run's folder."),
        rerun: Optional[list[str]] = typer.Option(None, "--rerun", metavar="RUN",
                                                  help="Run this run again (measured campaigns; its old record is "
                                                       "kept); repeatable (default: none)."),
        confirm: Optional[int] = typer.Option(None, "--confirm", min=1, metavar="N",
                                              help="After the campaign: run the predicted optimum N times and "
                                                   "compare their S/N with the prediction's interval "
                                                   "(default: no confirmation)."),
        confirm_worst: bool = typer.Option(False, "--confirm-worst",
                                           help="With --confirm: also run the worst combination N times."),
        max_runs: int = typer.Option(10_000, "--max-runs", min=1, metavar="N",
                                     help="Refuse (before any run) a campaign of more runs than this: design rows "
                                          "x noise conditions x replicates.")) -> None:
    """Run every run of the recipe's designed experiment on a backend; resumes where a killed campaign stopped."""
    no_stdout(output, "a campaign folder")
    from ..campaign.executors import server_started_early

    # the pool's fork server imports what runs need on another CPU while the recipe is loaded and checked (and
    # is stopped when the command ends, so that a refused campaign does not wait for its imports)
    with server_started_early(backend, executor=executor.value, port=port):
        _run(recipe, backend, output, jobs, executor, scheduler, restart, analyze, sets, timeout_s, execute, port,
             no_run_files, rerun, confirm, confirm_worst, max_runs)


def _run(recipe, backend, output, jobs, executor, scheduler, restart, analyze, sets, timeout_s, execute, port,
         no_run_files, rerun, confirm, confirm_worst, max_runs) -> None:
    """:func:`run`'s body."""
    from ..campaign.runner import run_campaign
    from ..errors import WorkError
    from ..recipe import load_recipe

    r = load_recipe(recipe, sets)
    if confirm_worst and confirm is None:
        from ..errors import InputError

        raise InputError("--confirm-worst: give --confirm N too (the number of runs of each combination)")
    if confirm is not None:
        _confirm(r, output, backend, confirm, confirm_worst, execute=execute, port=port, timeout_s=timeout_s,
                 keep_run_files=not no_run_files)
        return
    if r.experiment is not None and r.experiment.source == "measured":
        if jobs > 1 or executor is not Executor.local:
            from ..errors import InputError

            raise InputError(f"{recipe}: a measured campaign runs one run at a time and waits for its "
                             f"measurement: drop --jobs {jobs} / --executor {executor.value}")
        _run_measured(r, output, backend, restart=restart, execute=execute, port=port, rerun=rerun or [],
                      timeout_s=timeout_s, keep_run_files=not no_run_files, analyze=analyze)
        return
    if rerun:
        from ..errors import InputError

        raise InputError("--rerun: only for a measured campaign (experiment.source: measured); a backend "
                         "campaign re-runs what did not finish, or everything with --restart")
    with _Progress(stdout_is_terminal()) as progress:
        res = run_campaign(r, output, backend, jobs=jobs, executor=executor.value, scheduler=scheduler,
                           restart=restart, timeout_s=timeout_s, execute=execute, port=port,
                           keep_run_files=not no_run_files, progress=progress, max_runs=max_runs)
    counts = ", ".join(f"{n} {s}" for s, n in sorted(res.counts.items()))
    typer.echo(f"{len(res.runs)} runs: {counts} ({res.executed} run now, {res.skipped} done before) "
               f"in {res.wall_s:.2f} s; wrote {res.results_csv}")
    bad = res.failed
    if bad:
        shown = "; ".join(f"run {b.key} {b.status}: {b.error}" for b in bad[:3])
        more = f"; and {len(bad) - 3} more" if len(bad) > 3 else ""
        raise WorkError(f"{len(bad)} of {len(res.runs)} runs did not finish ({shown}{more}); their responses are "
                        f"empty in {res.results_csv}; run the same command again to retry them"
                        + ("; analysis skipped" if analyze else ""))
    if analyze:
        from ..fileio import write_text_atomic

        a = res.analyze()  # the results table in memory, with the experiment's responses, goal and terms
        text = a.to_text()
        write_text_atomic(Path(output) / "analysis.txt", text)
        typer.echo(text, nl=False)


def _prompt(req):  # a finplan.campaign.measured.MeasureRequest -> {name: text} or None (stop)
    from ..campaign.measured import parse_value
    from ..errors import InputError

    levels = ", ".join(f"{k}={v}" for k, v in req.levels.items())
    typer.echo(f"run {req.key} done ({levels}); measure it now (empty answer: stop, record later)")
    out = {}
    for spec in req.responses:
        if spec.name not in req.missing:
            continue
        while True:
            try:
                text = typer.prompt(f"  {spec.describe()}", default="", show_default=False)
            except (typer.Abort, EOFError) as exc:
                from ..errors import Terminated

                if isinstance(exc.__context__, Terminated):  # SIGTERM at the prompt (click made it Abort): exit 143
                    raise exc.__context__ from None
                return None
            if not text.strip():
                return None
            try:
                parse_value(spec, text)
            except InputError as exc:
                typer.echo(f"  {exc}; try again")
                continue
            out[spec.name] = text.strip()
            break
    return out


def _run_measured(r, output, backend, *, restart, execute, port, rerun, timeout_s, keep_run_files, analyze):
    import sys

    from ..campaign.measured import run_measured
    from ..errors import WorkError

    ask = _prompt if sys.stdin.isatty() else None
    with _Progress(stdout_is_terminal()) as progress:
        res = run_measured(r, output, backend, execute=execute, port=port, restart=restart, rerun=rerun, ask=ask,
                           progress=progress, keep_run_files=keep_run_files, timeout_s=timeout_s)
    st = res.status
    typer.echo(f"{st['runs']} runs: {st['done']} done, {st['measured']} measured ({res.executed} run now); "
               f"wrote {res.results_csv}")
    if res.failed is not None:
        raise WorkError(f"run {res.failed.key} {res.failed.status}: {res.failed.error}; the campaign stopped; "
                        f"run the same command again to retry it")
    if res.waiting is not None:
        names = " ".join(f"{x['name']}=VALUE" for x in st["responses"])
        typer.echo(f"run {res.waiting} waits for its measurement: finplan taguchi record {output} {res.waiting} "
                   f"{names} (or --from FILE.csv), then run the same command again to go on")
        return
    if analyze and res.complete:
        from ..doe.analysis import analyze as run_analysis
        from ..doe.analysis import read_results
        from ..fileio import write_text_atomic

        d = res.design
        a = run_analysis(read_results(res.results_csv), d.response_columns, d.goal,
                         factors=[f.name for f in d.factors])
        text = a.to_text()
        write_text_atomic(Path(output) / "analysis.txt", text)
        typer.echo(text, nl=False)


def _confirm(r, output, backend, n, worst, *, execute, port, timeout_s, keep_run_files):
    import sys

    from ..campaign.measured import confirm_campaign
    from ..errors import WorkError

    ask = _prompt if sys.stdin.isatty() else None
    with _Progress(stdout_is_terminal()) as progress:
        res = confirm_campaign(r, output, backend, n, worst=worst, execute=execute, port=port, ask=ask,
                               progress=progress, keep_run_files=keep_run_files, timeout_s=timeout_s)
    for c in res.results:
        setting = ", ".join(f"{k}={v}" for k, v in c.setting.items())
        ci = (f"confirmation interval [{c.ci_low:.3f}, {c.ci_high:.3f}] dB" if c.ci_low is not None
              else "no interval (no error variance)")
        line = f"{c.kind} ({setting}): predicted S/N {c.predicted_sn:.3f} dB, {ci}"
        if c.observed_sn is not None:
            verdict = {True: "inside: confirmed", False: "OUTSIDE: not confirmed", None: "not compared"}[c.inside]
            line += (f"; measured S/N {c.observed_sn:.3f} dB from {c.n} runs "
                     f"({', '.join(f'{v:g}' for v in c.values)}): {verdict}")
        else:
            line += f"; {len(c.values)} of {c.n} runs measured"
        typer.echo(line)
    typer.echo(f"wrote {Path(output) / 'confirmation.json'}")
    if res.failed is not None:
        raise WorkError(f"confirmation run {res.failed.key} {res.failed.status}: {res.failed.error}; "
                        f"run the same command again to retry it")
    if res.waiting is not None:
        typer.echo(f"confirmation run {res.waiting} waits for its measurement: finplan taguchi record {output} "
                   f"{res.waiting} NAME=VALUE..., then run the same command again")


class StatusFormat(str, Enum):
    text = "text"
    json = "json"


@taguchi_app.command("record")
def record(folder: Path = typer.Argument(..., metavar="DIR", help="Campaign folder of a measured campaign."),
           run: Optional[str] = typer.Argument(None, metavar="RUN", help="Run number (7) or key (7.2)."),
           values: Optional[list[str]] = typer.Argument(None, metavar="KEY=VALUE",
                                                        help="Measured values, e.g. ra_um=3.42 (unit optional)."),
           replicate: Optional[int] = typer.Option(None, "--replicate", min=1, metavar="N",
                                                   help="Replicate N of run RUN, the run key RUN.N (default: RUN as given)."),
           correct: bool = typer.Option(False, "--correct", help="Replace a value entered before (both are kept)."),
           from_csv: Optional[Path] = typer.Option(None, "--from", metavar="FILE",
                                                   help="Import measurements from a CSV: run[, replicate], one "
                                                        "column per response[, factor columns, checked] (default: none).")) -> None:
    """Enter a measured response of a run (or import a CSV of them); who and when are recorded."""
    from ..campaign.measured import import_csv
    from ..campaign.measured import record as record_values
    from ..errors import InputError

    if from_csv is not None:
        if run is not None or values:
            raise InputError("--from FILE.csv: give no RUN or KEY=VALUE with it")
        out = import_csv(folder, from_csv, correct=correct)
        typer.echo(f"recorded {len(out)} values from {from_csv} "
                   f"for {len({m.key for m in out})} runs")
        return
    if run is None:
        raise InputError("give RUN and KEY=VALUE (e.g. 7 ra_um=3.42), or --from FILE.csv")
    out = record_values(folder, run, values or [], replicate=replicate, correct=correct)
    shown = ", ".join(f"{m.name}={m.value:g}" + (" (correction)" if m.corrects is not None else "") for m in out)
    typer.echo(f"run {out[0].key}: recorded {shown} by {out[0].user} at {out[0].entered_utc}")


@taguchi_app.command("status")
def status(folder: Path = typer.Argument(..., metavar="DIR", help="Campaign folder of a measured campaign."),
           fmt: StatusFormat = typer.Option(StatusFormat.text, "--format", metavar="text|json",
                                              help="Output format (default: text).")) -> None:
    """What ran, what is measured, what is pending and the next run to set up."""
    from ..campaign.measured import status as campaign_status

    st = campaign_status(folder)
    if fmt is StatusFormat.json:
        from ..jsonio import json_text

        typer.echo(json_text(st, indent=2))
        return
    pend = ", ".join(str(k) for k in st["pending"]) or "none"
    typer.echo(f"{st['runs']} runs: {st['done']} done, {st['measured']} measured")
    typer.echo(f"waiting for a measurement: {pend}")
    typer.echo(f"next run to set up: {st['next'] if st['next'] is not None else 'none (all runs done)'}")
    if st["failed"]:
        typer.echo(f"failed: {', '.join(str(k) for k in st['failed'])}")


@taguchi_app.command("sheet")
def sheet(source: Path = typer.Argument(..., metavar="SOURCE",
                                        help="FACTORS.yaml, a recipe with an experiment: section, or a campaign "
                                             "folder (its measured values filled in)."),
          output: Path = typer.Option(..., "--output", "-o", metavar="FILE",
                                      help="HTML file to write (prints on A4); '-' is stdout.")) -> None:
    """A printable run sheet: run order, levels in units, set-up notes, empty boxes for the measurements."""
    from ..campaign.measured import run_sheet
    from ..errors import InputError
    from ..fileio import write_text_atomic
    from ._common import is_stdout

    if not is_stdout(output) and output.suffix.lower() not in (".html", ".htm"):
        raise InputError(f"{output}: a run sheet is HTML: give a .html file (or - for stdout)")
    from ._common import check_outputs

    check_outputs(("--output", output), inputs=[("the source", source)])
    text = run_sheet(source)
    if is_stdout(output):
        typer.echo(text, nl=False)
        return
    write_text_atomic(output, text)
    typer.echo(f"wrote {output}")
