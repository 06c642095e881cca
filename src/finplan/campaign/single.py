"""One run: recipe -> plan -> limit check -> backend -> run folder.

>>> from finplan.recipe import load_recipe                         # doctest: +SKIP
>>> out = run_recipe(load_recipe("recipes/sim-pidff.yaml"), "sim", "out/run1")   # doctest: +SKIP
>>> out.result.summary["ra_um"], sorted(out.files)                 # doctest: +SKIP
(0.41, ['recipe.resolved.yaml', 'summary.json', 'trace.csv'])

Files of a run folder: ``recipe.resolved.yaml`` (the exact inputs),
``summary.json``, ``trace.csv``, ``backend.log`` and whatever the backend
wrote itself (``program.ngc``, ``stream.log``, PNGs).  The folder is written
whole or not at all (:mod:`finplan.campaign.folders`): the run writes in a
temporary sibling folder that replaces ``out_dir`` once every file is there; a
failed run leaves what was there before untouched (a log of what was sent to a
machine excepted).  ``out_dir`` must be new, empty or an earlier run's folder.
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterator, Mapping

from ..backends import Backend, RunOptions, RunResult, dispatch, effective_capabilities, get_backend
from ..backends.base import StopRequest
from ..errors import BackendError, Interrupted, Terminated

if TYPE_CHECKING:  # pragma: no cover
    from ..limits import LimitReport
    from ..planning import Plan
    from ..recipe import Recipe

__all__ = ["BackendRef", "resolve_backend", "check_recipe", "run_recipe", "dry_run", "DryRun", "RunOutcome",
           "write_run_files", "summary_json"]

#: a backend by registry name, or a class / factory / instance (picklable by reference for worker processes)
BackendRef = Any
Planner = Callable[["Recipe"], "Plan"]


def resolve_backend(ref: BackendRef) -> Backend:
    """A backend from a registry name or a class, factory or instance."""
    if isinstance(ref, str):
        return get_backend(ref)
    if isinstance(ref, type) or (callable(ref) and not hasattr(ref, "run")):
        return ref()
    return ref


def check_recipe(backend: Backend, recipe: "Recipe") -> None:
    """The backend's own check of ``recipe`` before planning (its optional ``check_recipe``; InputError family)."""
    check = getattr(backend, "check_recipe", None)
    if callable(check):
        check(recipe)


def default_planner(recipe: "Recipe") -> "Plan":
    from ..planning import plan

    return plan(recipe)


@dataclass(frozen=True)
class RunOutcome:
    """A finished single run: the result and the files written (name -> path)."""

    plan: "Plan"
    result: RunResult
    files: dict[str, Path] = field(default_factory=dict)
    limits: "LimitReport | None" = None
    replaced: bool = False  # the run folder held an earlier run, replaced whole


@dataclass(frozen=True)
class DryRun:
    """What a run would do: the plan, its limit report and what would be sent (backend preview)."""

    plan: "Plan"
    limits: "LimitReport"
    backend: str
    moves_hardware: bool
    preview: str


def summary_json(summary: Mapping[str, Any]) -> str:
    """``summary.json`` text: NaN (not applicable) written as null, so any JSON reader takes it."""
    from ..jsonio import json_text

    return json_text(dict(summary), indent=2, newline=True)


def _trace_csv(result: RunResult, plan: "Plan") -> str:
    import io

    import pandas as pd

    frame = pd.DataFrame(result.trace) if result.trace else plan.trajectory.to_pandas()
    buf = io.StringIO()
    frame.to_csv(buf, index=False, lineterminator="\n")
    return buf.getvalue()


def write_run_files(out_dir: str | Path, recipe: "Recipe", result: RunResult, plan: "Plan",
                    trace: bool = True) -> dict[str, Path]:
    """Write a run folder's files atomically: recipe.resolved.yaml, summary.json, trace.csv, backend.log.

    A file the backend wrote itself (named in ``result.files``) is kept as it is.

    ``trace.csv`` holds the backend's trace, or the planned trajectory for a
    backend that has none (a program backend: the trajectory is what it sent).
    """
    from ..fileio import write_text_atomic

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    own = {str(name) for name in result.files}  # the backend wrote its own (sim: summary.json and trace.csv)
    texts = {"recipe.resolved.yaml": recipe.to_yaml()}
    if "summary.json" not in own:
        texts["summary.json"] = summary_json(result.summary)
    if trace and "trace.csv" not in own:  # formatted only when the backend did not write it
        texts["trace.csv"] = _trace_csv(result, plan)
    if result.log and "backend.log" not in own:
        texts["backend.log"] = "\n".join(result.log) + "\n"
    for name, text in texts.items():
        write_text_atomic(out / name, text)
        files[name] = out / name
    for name, path in result.files.items():
        files.setdefault(str(name), Path(path))
    return files


#: how long a backend told to stop (timeout, SIGTERM, Ctrl-C) has to stop the machine and return [s]
#: (an upper bound: it returns as soon as the backend has; the grbl stop takes at most its hold_wait_s)
STOP_WAIT_S = 30.0


@contextlib.contextmanager
def _signals_noted(signalled: list[int]) -> Iterator[None]:
    """SIGTERM (and SIGINT, when Python's default handles it) noted in ``signalled`` instead of acting.

    Installed for the duration of a run that moves hardware, in the main
    thread only (elsewhere signals cannot be handled).  The handler raises
    nothing: an exception raised into ``Thread.join`` can leave the thread
    marked as ended while it runs (CPython gh-90882), and the caller, waiting
    in short slices, turns the note into the stop.  A further signal once one
    is noted is ignored, so a second Ctrl-C cannot cut the feed hold short.
    The previous handlers are put back.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_signal(signum: int, frame: Any) -> None:
        if not signalled:
            signalled.append(signum)

    previous: dict[int, Any] = {}
    for sig, ours in ((signal.SIGTERM, lambda h: h is not signal.SIG_IGN),
                      (signal.SIGINT, lambda h: h is signal.default_int_handler)):
        if ours(signal.getsignal(sig)):
            previous[sig] = signal.signal(sig, on_signal)
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _join(th: threading.Thread, timeout_s: float | None, signalled: list[int] | None = None) -> bool:
    """Wait for ``th`` (None: for ever) in short slices, until it ends or a signal is noted; True if it ended."""
    end = None if timeout_s is None else time.monotonic() + timeout_s
    while th.is_alive() and not signalled:
        left = 0.25 if end is None else min(0.25, end - time.monotonic())
        if left <= 0:
            break
        th.join(left)
    return not th.is_alive()


def _guarded(fn: Callable[[StopRequest], RunResult], name: str, timeout_s: float | None,
             moves_hardware: bool) -> RunResult:
    """Run ``fn(stop)``; on its timeout, SIGTERM or Ctrl-C, tell the backend to stop and wait for it.

    A run that neither moves hardware nor has a timeout runs here, in this
    thread.  Otherwise it runs in a worker thread while this one waits: at the
    timeout, or when SIGTERM or Ctrl-C comes (a run that moves hardware,
    :func:`_signals_noted`), ``stop`` is set, the backend stops the machine
    (grbl: feed hold and soft reset; ur: the dashboard's ``stop``) and the
    worker is joined, at most :data:`STOP_WAIT_S` (a backend that moves no
    hardware is not waited for).  Then :class:`BackendError` (timeout, exit 1),
    :class:`Terminated` (SIGTERM, exit 143) or :class:`Interrupted` (Ctrl-C,
    exit 130), each saying what the backend did.
    """
    stop = StopRequest()
    if timeout_s is None and not moves_hardware:
        return fn(stop)
    box: dict[str, Any] = {}

    def target() -> None:
        try:
            box["result"] = fn(stop)
        except BaseException as exc:  # noqa: BLE001 - handed to the caller
            box["error"] = exc

    # daemon: a backend deaf to the stop request does not keep the process alive past STOP_WAIT_S
    th = threading.Thread(target=target, name=f"finplan-run-{name}", daemon=True)

    def how_it_stopped() -> str:
        """``; <what the backend did>`` once it stopped (a backend that moves no hardware is not waited for)."""
        if not moves_hardware:
            return ""
        if not _join(th, STOP_WAIT_S):
            return f"; backend '{name}' did not stop within {STOP_WAIT_S:g} s of being told to"
        error = box.get("error")
        return "; " + (" ".join(str(error).split()) if error is not None else f"backend '{name}' had finished")

    signalled: list[int] = []
    with (_signals_noted(signalled) if moves_hardware else contextlib.nullcontext()):
        th.start()
        try:
            ended = _join(th, timeout_s, signalled)
        except KeyboardInterrupt:  # Ctrl-C where SIGINT is not ours (another handler raised it)
            signalled.append(signal.SIGINT)
            ended = False
        if signalled:
            kind = Terminated if signalled[0] == signal.SIGTERM else Interrupted
            stop.request(str(kind()))  # "terminated (SIGTERM)", "interrupted"
            raise kind(f"{kind()}{how_it_stopped()}")
        if not ended:
            stop.request(f"timed out after {timeout_s:g} s")
            said, how = f"backend '{name}' timed out after {timeout_s:g} s", how_it_stopped()
            if how.startswith(f"; {said}"):  # the backend's own clock ran out as ours did, and said so itself
                raise BackendError(how[2:])
            raise BackendError(f"{said}{how}")
    if "error" in box:
        raise box["error"]
    return box["result"]


def run_recipe(recipe: "Recipe", backend: BackendRef = "sim", out_dir: str | Path | None = None, *,
               execute: bool = False, port: str | None = None, plot: str | Path | None = None,
               timeout_s: float | None = None, extra: Mapping[str, Any] | None = None,
               planner: Planner | None = None, trace: bool = True,
               progress: Callable[[float, str], None] | None = None) -> RunOutcome:
    """Plan ``recipe``, check it against the machine limits, run it on ``backend``, write ``out_dir``.

    Raises :class:`~finplan.errors.LimitError` (nothing sent) on a limit
    violation, :class:`~finplan.errors.BackendError` when the backend fails or
    takes longer than ``timeout_s``; nothing is written in ``out_dir`` by
    finplan then (a backend's own log of what it sent stays: in ``out_dir``
    when it was new or empty, else in ``<out_dir>.failed``).  ``out_dir`` must
    be new, empty or a finplan run folder, which the run replaces whole
    (:func:`~finplan.campaign.folders.check_run_folder`, before any work;
    :class:`~finplan.errors.OutputPathError` otherwise).

    A run that moves hardware, or has a timeout, runs in a worker thread; at
    the timeout, or on SIGTERM or Ctrl-C during a hardware run (handled
    while it runs, main thread only), the backend is told to stop
    (``options.stop``: feed hold and reset, the robot program's stop) and
    waited for before this returns: :class:`~finplan.errors.BackendError`
    (timeout), :class:`~finplan.errors.Terminated` (SIGTERM, exit 143) or
    :class:`~finplan.errors.Interrupted` (Ctrl-C, exit 130).

    ``plot``: a picture file (``.png``) of the run's views as panels of one
    figure (:func:`finplan.plots.run.run_figure`); its extension is checked
    before any work (InputError), it is drawn once the run succeeded and
    written last, atomically.
    """
    from ..limits import enforce_limits
    from .folders import check_run_folder, failed_run, moved_paths, new_stage, publish_run, staged

    if out_dir is not None:
        check_run_folder(out_dir)  # before any work: a folder a run may not replace is refused (D16)
    plot_kind = None
    if plot is not None:
        from ..plots import check_plot_path
        from ..plots.run import FORMATS as PLOT_FORMATS

        plot_kind = check_plot_path(plot, PLOT_FORMATS)
    be = resolve_backend(backend)
    name = getattr(be, "name", str(backend))
    check_recipe(be, recipe)
    the_plan = (planner or default_planner)(recipe)
    report = enforce_limits(the_plan)
    opts = RunOptions(out_dir=None if out_dir is None else Path(out_dir), execute=execute, port=port,
                      timeout_s=timeout_s, extra=dict(extra or {}), progress=progress)
    moves_hardware = effective_capabilities(be, opts).moves_hardware
    # the run's files go to a temporary sibling folder, put in place whole once the run succeeded (D15)
    stage = None if out_dir is None else new_stage(out_dir)
    opts = staged(opts, stage)
    t0 = time.perf_counter()

    def go(stop: StopRequest) -> RunResult:
        return dispatch(the_plan, be, dataclasses.replace(opts, stop=stop), check=lambda p: report)

    try:
        result = _guarded(go, name, timeout_s, moves_hardware)
    except BaseException as exc:
        failed_run(exc, stage, out_dir)
        raise
    try:
        if "wall_s" not in result.summary:
            result.summary["wall_s"] = time.perf_counter() - t0
        picture = None
        if plot_kind is not None:
            from ..plots.run import render_run

            picture = render_run(the_plan, result, plot_kind)  # drawn before any file is written
        files: dict[str, Path] = {}
        replaced = False
        if stage is not None:
            files = write_run_files(stage, recipe, result, the_plan, trace)
            inside = picture is not None and Path(plot).parent.resolve() == Path(out_dir).resolve()
            if inside:  # a picture in the run folder is one of its files: put in place with them
                from ..plots import write_picture

                files["plot"] = write_picture(stage / Path(plot).name, picture)
                picture = None
            replaced = publish_run(stage, out_dir)
            files = moved_paths(files, stage, Path(out_dir))
            result.files = moved_paths(dict(result.files), stage, Path(out_dir))
        if picture is not None:
            from ..plots import write_picture

            files["plot"] = write_picture(plot, picture)
    except BaseException as exc:
        failed_run(exc, stage, out_dir)
        raise
    return RunOutcome(the_plan, result, files, report, replaced)


def dry_run(recipe: "Recipe", backend: BackendRef = "sim", *, port: str | None = None,
            planner: Planner | None = None) -> DryRun:
    """Plan and check ``recipe`` and say what ``backend`` would send; nothing acts, nothing is written.

    A backend may offer ``preview(plan, options) -> str`` (the program it
    would send); otherwise the preview describes the plan.
    """
    from ..limits import enforce_limits

    be = resolve_backend(backend)
    check_recipe(be, recipe)
    the_plan = (planner or default_planner)(recipe)
    report = enforce_limits(the_plan)
    name = getattr(be, "name", str(backend))
    opts = RunOptions(port=port)
    caps = effective_capabilities(be, opts)
    fn = getattr(be, "preview", None)
    if callable(fn):
        text = fn(the_plan, opts)
    else:
        tr = the_plan.trajectory
        text = (f"{name} would run {tr.n} trajectory points, {tr.length_mm:.6g} mm in {tr.duration_s:.6g} s "
                f"at force {recipe.process.force_n:g} N")
    return DryRun(the_plan, report, name, caps.moves_hardware, text)
