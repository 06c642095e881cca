"""A designed experiment that runs itself: design rows -> recipe variants -> backend -> store -> results.csv.

>>> from finplan.recipe import load_recipe                                    # doctest: +SKIP
>>> res = run_campaign(load_recipe("recipes/grinding-l18.yaml"), "out/l18", "sim", jobs=2)   # doctest: +SKIP
>>> res.counts, res.results_csv                                             # doctest: +SKIP
({'done': 18}, PosixPath('out/l18/results.csv'))

The recipe's ``experiment:`` section names the array, the response and goal,
and maps every factor level to recipe keys (a level may set several).  The
design is :mod:`finplan.doe`'s (:meth:`finplan.doe.spec.ExperimentSpec.design`,
the same as ``taguchi design`` makes of the section): its rows carry the recipe
overrides of every run, under each noise condition of the outer array and each
replicate; this module only runs them.  Replicate ``i`` (1-based) runs with
``seed + i - 1``, so replicate 1 of a row is exactly ``finplan run`` of the
recipe with that row's overrides.

Every finished run is committed to the store (:mod:`finplan.campaign.store`)
before the next result is taken; a re-run of the same campaign skips the
runs already done.  A run that raises is recorded as failed with its error,
one that takes longer than ``timeout_s`` as timed out, and the campaign goes
on.  ``results.csv`` (``run``, one column per factor with the level labels,
the response or one response column per replicate and noise condition, named
as in ``taguchi design``'s run sheet) is what ``taguchi analyze`` reads; ``runs.csv`` holds every run with its status and summary.
The analysis of a campaign (:meth:`CampaignResult.analyze`) takes the same table in memory
(:func:`results_table`), not the file read back.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable, Iterator, Mapping

from ..errors import DesignError, FinplanError, InputError, Interrupted, Terminated
from .single import BackendRef, Planner, resolve_backend, run_recipe
from .single import check_recipe as backend_check
from .store import PlannedRun  # noqa: F401  (re-exported: the runs a campaign plans)

if TYPE_CHECKING:  # pragma: no cover
    from ..doe.analysis import Analysis
    from ..doe.design import Design, Factor
    from ..recipe import Recipe
    from .store import StoredRun

__all__ = ["PlannedRun", "CampaignDesign", "design_campaign", "check_runs", "check_size", "check_response",
           "MAX_RUNS", "RunTask", "TaskOutcome", "execute_task",
           "ProgressEvent", "CampaignResult", "run_campaign", "campaign_fingerprint", "write_results",
           "prepare_worker", "WARM_MODULES", "results_table"]


@dataclass(frozen=True)
class CampaignDesign:
    """The runs of a campaign: the experiment's :class:`~finplan.doe.design.Design` and, for each of its
    observations, the run that makes it (key, seed, recipe overrides)."""

    design: "Design"
    goal: str
    runs: tuple[PlannedRun, ...]

    @property
    def array(self) -> str:
        return self.design.array.name

    @property
    def factors(self) -> "tuple[Factor, ...]":
        return self.design.factors

    @property
    def noise_factors(self) -> "tuple[Factor, ...]":
        return self.design.noise_factors

    @property
    def columns(self) -> dict[str, int]:
        """Array column (1-based) of each factor."""
        return {f.name: c for f, c in zip(self.design.factors, self.design.columns)}

    @property
    def n_rows(self) -> int:
        return self.design.n_runs

    @property
    def replicates(self) -> int:
        return self.design.replicates

    @property
    def n_noise(self) -> int:
        return self.design.n_outer

    @property
    def per_row(self) -> int:
        return self.design.n_outer * self.design.replicates

    @property
    def response(self) -> str:
        return self.design.response

    @property
    def response_columns(self) -> list[str]:
        """``taguchi design``'s response columns: ``ra_um``, ``ra_um_1 ..``, ``ra_um_N1 ..``, ``ra_um_N1r1 ..``."""
        return list(self.design.response_columns)

    @property
    def terms(self) -> list[str]:
        """The analysis's model: the factors and the experiment's interactions (``A*B``)."""
        return list(self.design.terms)


#: runs a campaign may hold (design rows x noise conditions x replicates) unless ``max_runs`` says more
#: (``taguchi run --max-runs N``): an L27 with an L9 outer array and 10 replicates is 2,430
MAX_RUNS = 10_000


def check_size(recipe: "Recipe", design: "Design", max_runs: int | None = MAX_RUNS) -> None:
    """Refuse a campaign of more than ``max_runs`` runs (DesignError, exit 2), before any run is made;
    None: no bound."""
    total = design.n_runs * design.n_outer * design.replicates
    if max_runs is not None and total > max_runs:
        raise DesignError(f"{recipe.source}: experiment: {total:,} runs ({design.n_runs} rows x {design.n_outer} "
                          f"noise condition{'s' if design.n_outer != 1 else ''} x {design.replicates} "
                          f"replicate{'s' if design.replicates != 1 else ''}), more than a campaign's "
                          f"{max_runs:,} (fewer replicates or noise factors, or taguchi run --max-runs {total})")


def _plan_runs(recipe: "Recipe", max_runs: int | None = MAX_RUNS) -> CampaignDesign:
    exp = recipe.experiment
    if exp is None:
        raise InputError(f"{recipe.source}: has no experiment: section (array, response, goal, factors)")
    try:
        design = exp.design(default_seed=recipe.seed)
    except DesignError as exc:
        raise DesignError(f"{recipe.source}: experiment: {exc}") from None
    check_size(recipe, design, max_runs)
    for section, fs in (("factors", design.factors), ("noise", design.noise_factors)):
        for f in fs:
            if not f.sets_recipe:
                raise DesignError(f"{recipe.source}: experiment.{section}.{f.name}: its levels set no recipe key; "
                                  f"a campaign needs {{key: recipe.key, levels: [...]}} or "
                                  f"{{label: {{recipe.key: value}}}}")
    per_row = design.n_outer * design.replicates
    runs = []
    for seq, obs in enumerate(design.runs()):
        overrides: dict[str, Any] = dict(obs.overrides)
        seed = int(overrides.get("seed", recipe.seed)) + (obs.replicate - 1)
        overrides["seed"] = seed
        k = (obs.condition - 1) * design.replicates + obs.replicate
        key = str(obs.run) if per_row == 1 else f"{obs.run}.{k}"
        runs.append(PlannedRun(key, seq, obs.run, obs.condition, obs.replicate, seed, dict(obs.levels), overrides))
    return CampaignDesign(design, exp.goal, tuple(runs))


def _check_plan(variant: "Recipe", planner: Planner | None, backend: Any) -> None:
    """Plan ``variant`` (shared per distinct path, :func:`finplan.campaign.plans.shared_plan`) and check
    the plan against ``machine:`` (:func:`finplan.limits.check_limits`) and the backend's optional
    ``check_plan(plan)``.  A plan that cannot be made for a reason other than its input (a WorkError, or
    any other failure) is left to the run, which records it as failed."""
    from ..limits import check_limits

    if planner is None:
        from .plans import shared_plan as planner
    try:
        the_plan = planner(variant)
    except InputError:
        raise
    except Exception:  # noqa: BLE001 - the run fails the same way and records it (the campaign goes on)
        return
    report = check_limits(the_plan)
    if not report.ok:
        from ..errors import LimitError

        raise LimitError(report.message(variant.source, "nothing was sent"))
    check = getattr(backend, "check_plan", None) if backend is not None else None
    if callable(check):
        check(the_plan)


def check_runs(recipe: "Recipe", design: CampaignDesign, backend: Any = None, *, plans: bool = False,
               planner: Planner | None = None, before_plans: Callable[[], None] | None = None) -> None:
    """Build every run's recipe and check it, before any run starts.

    Each run's recipe goes through the recipe validation of ``load_recipe``
    (:meth:`~finplan.recipe.Recipe.with_overrides`), then the limits known
    without a plan (the commanded forces and their current against ``machine:``,
    :func:`finplan.limits.check_constants`), then, when ``backend`` (an
    instance) offers it, the backend's own ``check_recipe(recipe)`` (the sim
    backend: the actuator's largest force, every gain known, the bounds of its
    work).  With ``plans``, every distinct variant is also planned (with
    ``planner``, default the shared planner: each distinct path once) and its
    plan checked against every ``machine:`` limit (feed, acceleration, jerk,
    workspace, joints, non-finite values) and the backend's optional
    ``check_plan(plan)``; each run checks its plan again before anything is sent.

    ``before_plans`` is called once every run's recipe has passed, before the first plan is made (the
    campaign starts its workers then).

    Raises the error of the first invalid run (the InputError family, exit 2),
    naming the run, its factor levels and the key, and counting the others.
    """
    from ..errors import LimitError
    from ..limits import check_constants

    variants: dict[str, "Recipe"] = {}

    def cheap(variant: "Recipe") -> None:
        over = check_constants(variant)
        if over:
            raise LimitError(f"{variant.source}: {'; '.join(v.message for v in over)}")
        if backend is not None:
            backend_check(backend, variant)

    def each(check: Callable[["Recipe"], None]) -> None:
        # one check per distinct variant (the seed leaves the recipe's checks alone), its error for every run
        found: dict[str, FinplanError | None] = {}
        bad: list[tuple[PlannedRun, FinplanError]] = []
        for run in design.runs:
            sig = repr(sorted((k, repr(v)) for k, v in run.overrides.items() if k != "seed"))
            if sig not in found:
                err: FinplanError | None = None
                try:
                    if sig not in variants:
                        variants[sig] = recipe.with_overrides(run.overrides)
                    check(variants[sig])
                except InputError as exc:
                    err = exc
                found[sig] = err
            if found[sig] is not None:
                bad.append((run, found[sig]))  # type: ignore[arg-type]
        if bad:
            _refuse(bad)

    each(cheap)  # every run's recipe first: a bad level is found before any path is planned
    if before_plans is not None:
        before_plans()
    if plans:
        each(lambda variant: _check_plan(variant, planner, backend))


def _refuse(bad: list[tuple[PlannedRun, FinplanError]]) -> None:
    """Raise the error of the first invalid run, naming its levels and counting the others."""
    run, exc = bad[0]
    others = [r.key for r, _ in bad[1:]]
    more = ""
    if others:
        shown = ", ".join(others[:8]) + (f" and {len(others) - 8} more" if len(others) > 8 else "")
        more = f"; run{'s' if len(others) > 1 else ''} {shown} {'are' if len(others) > 1 else 'is'} invalid too"
    levels = ", ".join(f"{k}={v}" for k, v in run.levels.items())
    raise type(exc)(f"{exc} (run {run.key}: {levels}{more}); no run was started") from None


def check_response(recipe: "Recipe", design: CampaignDesign, backend: Any, name: str = "") -> None:
    """Refuse a response the backend's summary does not hold (DesignError, exit 2), before any run; checked
    when the backend declares its ``summary_keys`` (a sequence of names, or a callable returning one)."""
    keys = getattr(backend, "summary_keys", None)
    if callable(keys):
        keys = keys()
    if keys is None:
        return
    keys = set(keys) | {"wall_s"}  # run_recipe adds the wall time when a backend does not
    if design.response not in keys:
        import difflib

        near = difflib.get_close_matches(design.response, sorted(keys), n=1)
        hint = f" (did you mean '{near[0]}'?)" if near else ""
        who = f"backend '{name}'" if name else "the backend"
        raise DesignError(f"{recipe.source}: experiment.response: '{design.response}' is not in the summary of "
                          f"{who}{hint}; it has: {', '.join(sorted(keys))}; no run was started")


def design_campaign(recipe: "Recipe", max_runs: int | None = None) -> CampaignDesign:
    """The runs of the recipe's ``experiment:`` section (at most ``max_runs`` if given, :func:`check_size`:
    :func:`run_campaign` bounds a backend campaign, a measured one runs at the pace of its measurements);
    every run's recipe is validated here (:func:`check_runs` without a backend)."""
    design = _plan_runs(recipe, max_runs)
    check_runs(recipe, design)
    return design


def _surface_digest(recipe: "Recipe") -> str | None:
    import hashlib

    paths = {str(recipe.surface)}
    if recipe.path.file is not None:  # a program path: the program's bytes make the campaign too
        paths.add(str(recipe.path.file))
    exp = recipe.experiment
    factors = (exp.factor_list() + exp.noise_list()) if exp is not None else ()
    paths |= {str(v) for f in factors for i in range(1, f.n_levels + 1)
              for k, v in f.overrides(i).items() if k == "surface"}
    h = hashlib.sha256()
    for p in sorted(paths):
        try:
            h.update(Path(p).read_bytes())
        except OSError:
            h.update(f"<missing {p}>".encode())
    return h.hexdigest()


def campaign_fingerprint(recipe: "Recipe", design: CampaignDesign, backend: str, backend_version: str = "") -> str:
    """What makes two campaigns the same: the resolved recipe (defaults filled in), the surface bytes,
    the backend and its version, and the runs."""
    from .store import fingerprint

    return fingerprint({"recipe": recipe.to_dict(), "surface_sha256": _surface_digest(recipe), "backend": backend,
                        "backend_version": backend_version, "runs": [(r.key, r.overrides) for r in design.runs]})


# --- one run, in a worker ------------------------------------------------------------------------


@dataclass(frozen=True)
class RunTask:
    """Everything a worker needs for one run (picklable)."""

    key: str
    recipe: "Recipe"
    overrides: dict[str, Any]
    backend: BackendRef
    run_dir: str | None
    response: str
    execute: bool = False
    port: str | None = None
    plot: bool = False  # also draw the run's picture, run_dir/run.png
    extra: Mapping[str, Any] = field(default_factory=dict)
    planner: Planner | None = None
    trace: bool = True


@dataclass(frozen=True)
class TaskOutcome:
    """A finished run as a worker reports it: status ``done`` | ``failed`` | ``timeout``."""

    key: str
    status: str
    summary: dict[str, Any] | None
    error: str | None
    wall_s: float


def _describe(exc: BaseException) -> str:
    if isinstance(exc, FinplanError):
        return " ".join(str(exc).split())
    tb = traceback.extract_tb(exc.__traceback__)
    where = f" (at {Path(tb[-1].filename).name}:{tb[-1].lineno} in {tb[-1].name})" if tb else ""
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}{where}"


def _plain(summary: Mapping[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in summary.items():
        if hasattr(v, "item") and not isinstance(v, (str, bytes)):
            v = v.item()
        out[str(k)] = v
    return out


#: modules every run imports (planning, surfaces, trajectories, file writers): a worker imports them before its
#: run's clock starts, and the local pool's forkserver preloads them once (with the backend's ``warm_modules``:
#: executors.forkserver_preload); pandas and scipy.interpolate are left to the runs that use them (1.2 s of
#: the server's start-up, which the first worker waits for, against 0.35 s)
WARM_MODULES = ("numpy", "yaml", "finplan.recipe", "finplan.planning",
                "finplan.geometry", "finplan.geometry.nurbs", "finplan.toolpaths", "finplan.trajectory",
                "finplan.limits", "finplan.fileio", "finplan.backends", "finplan.campaign.single",
                "finplan.campaign.plans", "finplan.csvfmt")

_warm: set[str] = set()


def prepare_worker(backend: BackendRef) -> None:
    """Make this process ready to run tasks on ``backend`` before any run's clock starts.

    Imports :data:`WARM_MODULES`, resolves the backend (importing its module) and
    calls its optional ``warm_up()`` (e.g. the sim backend loads its compiled
    loop); once per process and backend.  Never raises: whatever fails here fails
    again, and is reported, in the run.
    """
    import importlib

    if "" not in _warm:
        for name in WARM_MODULES:
            try:
                importlib.import_module(name)
            except Exception:  # noqa: BLE001 - reported by the run that needs it
                pass
        _warm.add("")
    tag = backend if isinstance(backend, str) else (f"{getattr(backend, '__module__', '')}."
                                                     f"{getattr(backend, '__qualname__', type(backend).__qualname__)}")
    if tag in _warm:
        return
    _warm.add(tag)
    try:
        warm = getattr(resolve_backend(backend), "warm_up", None)
        if callable(warm):
            warm()
    except Exception:  # noqa: BLE001 - reported by the run
        pass


def execute_task(task: RunTask) -> TaskOutcome:
    """Run one task; never raises for a failure of the run (it is reported as ``failed``)."""
    t0 = time.perf_counter()
    try:
        recipe = task.recipe.with_overrides(task.overrides)
        picture = Path(task.run_dir) / "run.png" if task.plot and task.run_dir is not None else None
        planner = task.planner
        if planner is None:  # the surface and each distinct path planned once per worker (campaign.plans)
            from .plans import shared_plan as planner
        out = run_recipe(recipe, task.backend, task.run_dir, execute=task.execute, port=task.port, plot=picture,
                         extra=task.extra, planner=planner, trace=task.trace)
        summary = _plain(out.result.summary)
        if task.response not in summary:
            raise InputError(f"the backend's summary has no '{task.response}' (experiment.response); "
                             f"it has: {', '.join(sorted(summary))}")
        return TaskOutcome(task.key, "done", summary, None, time.perf_counter() - t0)
    except Exception as exc:  # noqa: BLE001 - recorded, the campaign goes on
        return TaskOutcome(task.key, "failed", None, _describe(exc), time.perf_counter() - t0)


# --- the campaign ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class ProgressEvent:
    """One run finished (or was found finished): for progress bars and logs."""

    done: int
    total: int
    key: str
    status: str
    wall_s: float | None
    error: str | None
    skipped: bool = False


@dataclass(frozen=True)
class CampaignResult:
    """The campaign after this call."""

    folder: Path
    design: CampaignDesign
    runs: tuple["StoredRun", ...]
    results_csv: Path
    runs_csv: Path
    executed: int
    skipped: int
    wall_s: float

    @property
    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for r in self.runs:
            out[r.status] = out.get(r.status, 0) + 1
        return out

    @property
    def failed(self) -> list["StoredRun"]:
        return [r for r in self.runs if r.status != "done"]

    def results_frame(self):
        """The results table in memory (what ``results.csv`` holds): :func:`results_table`."""
        return results_table(self.design, self.runs)

    def analyze(self, **options: Any) -> "Analysis":
        """:func:`finplan.doe.analysis.analyze` of the results table in memory, with the experiment's
        response columns, goal and terms (factors and interactions); ``options`` go to ``analyze``."""
        from ..doe.analysis import analyze

        d = self.design
        return analyze(self.results_frame(), d.response_columns, d.goal, factors=d.terms, **options)


def _csv_text(rows: list[dict[str, Any]], columns: list[str]) -> str:
    import csv
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n", extrasaction="ignore")
    w.writeheader()
    for row in rows:
        w.writerow({k: ("" if v is None else (repr(v) if isinstance(v, float) else v)) for k, v in row.items()})
    return buf.getvalue()


def _num(v: Any) -> Any:
    import math

    if isinstance(v, (int, float)) and not isinstance(v, bool):
        f = float(v)
        return None if math.isnan(f) else f
    return v


def _results_rows(design: CampaignDesign, runs: Iterable["StoredRun"]) -> tuple[list[dict[str, Any]], list[str]]:
    """The rows of the results table (one per design row) and its columns."""
    by_row: dict[int, dict[str, Any]] = {}
    for r in runs:
        row = by_row.setdefault(r.row, {"run": r.row, **{f.name: r.levels.get(f.name, "") for f in design.factors}})
        col = design.design.response_column(r.noise, r.replicate)
        value = (r.summary or {}).get(design.response) if r.status == "done" else None
        row[col] = _num(value)
    results_cols = ["run"] + [f.name for f in design.factors] + design.response_columns
    return [by_row[k] for k in sorted(by_row)], results_cols


def results_table(design: CampaignDesign, runs: Iterable["StoredRun"]):
    """The results table as ``results.csv`` holds it, in memory: ``run``, the factors' level labels (text),
    the response columns (float, NaN where a run is not done).

    Returns
    -------
    pandas.DataFrame, (n_rows, 1 + n_factors + n_response_columns)
    """
    import numpy as np
    import pandas as pd

    rows, cols = _results_rows(design, runs)
    data: dict[str, Any] = {"run": np.array([r["run"] for r in rows], dtype=np.int64)}
    for f in design.factors:
        data[f.name] = pd.Series([str(r[f.name]) for r in rows], dtype=object)
    for c in design.response_columns:
        cells = [np.nan if r.get(c) is None else r[c] for r in rows]
        try:
            data[c] = np.array(cells, dtype=float)
        except (TypeError, ValueError):  # a backend's non-numeric response: kept as given (analysis says so)
            data[c] = pd.Series(cells, dtype=object)
    return pd.DataFrame(data, columns=cols)


def write_results(folder: Path, design: CampaignDesign, runs: Iterable["StoredRun"]) -> tuple[Path, Path]:
    """Write ``results.csv`` (what ``taguchi analyze`` reads) and ``runs.csv`` (every run) atomically."""
    from ..fileio import write_text_atomic

    runs = list(runs)
    results, results_cols = _results_rows(design, runs)
    keys: list[str] = []
    for r in runs:
        for k in (r.summary or {}):
            if k not in keys:
                keys.append(k)
    run_cols = (["key", "run", "noise", "replicate", "seed", "status", "attempts", "error"]
                + [f.name for f in design.factors + design.noise_factors] + keys)
    run_rows = [{"key": r.key, "run": r.row, "noise": r.noise, "replicate": r.replicate, "seed": r.seed,
                 "status": r.status, "attempts": r.attempts, "error": r.error, **r.levels,
                 **{k: _num(v) for k, v in (r.summary or {}).items()}} for r in runs]
    results_csv, runs_csv = folder / "results.csv", folder / "runs.csv"
    write_text_atomic(results_csv, _csv_text(results, results_cols))
    write_text_atomic(runs_csv, _csv_text(run_rows, run_cols))
    return results_csv, runs_csv


def _backend_name(ref: BackendRef) -> str:
    if isinstance(ref, str):
        return ref
    return str(getattr(ref, "name", None) or getattr(ref, "__qualname__", None) or type(ref).__name__)


class _CampaignTerminated(Terminated):
    """SIGTERM to the campaign's own process, raised where its main thread is (see :func:`_sigterm_raises`)."""


def stopped_error(why: str = "terminated (SIGTERM)") -> str:
    """The error recorded for a run the campaign stopped (``why``: SIGTERM, Ctrl-C); it runs again on resume."""
    return f"stopped: the campaign was {why}; it runs again when the campaign is resumed"


#: the error recorded for a run the campaign stopped because it was terminated
STOPPED_ERROR = stopped_error()


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def _sigterm_raises() -> Iterator[None]:
    """SIGTERM (``timeout(1)``, systemd, ``docker stop``) raises :class:`_CampaignTerminated` in the main thread.

    Python's default would end the campaign at once: no ``Error:`` line, exit -15, its workers
    orphaned (they notice and stop their machines, see :func:`finplan.campaign.executors._watch_parent`).
    Raised instead, the exception leaves the executor, which stops its workers (SIGTERM: a hardware
    run feed-holds its machine first) and waits for them, then the store records the stopped runs.
    A second SIGTERM while that happens is ignored, so it cannot cut the stop short.  Installed only
    in the main thread over Python's default handler; the previous handler is put back.
    """
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        yield
        return

    def on_term(signum: int, frame: Any) -> None:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        raise _CampaignTerminated()

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_campaign(recipe: "Recipe", folder: str | Path, backend: BackendRef = "sim", *, jobs: int = 1,
                 executor: str = "local", scheduler: str | None = None, restart: bool = False,
                 timeout_s: float | None = None, execute: bool = False, port: str | None = None,
                 plot: bool = False, keep_run_files: bool = True, planner: Planner | None = None,
                 start_method: str | None = None, progress: Callable[[ProgressEvent], None] | None = None,
                 extra: Mapping[str, Any] | None = None, max_runs: int | None = MAX_RUNS) -> CampaignResult:
    """Run (or resume) the recipe's designed experiment on ``backend``; see the module docstring.

    jobs : worker processes (``local``), or workers of the LocalCluster started
        when ``executor="dask"`` is given no ``scheduler``.
    executor : ``local`` (a process pool) or ``dask`` (``scheduler`` address, e.g. ``tcp://host:8786``).
    timeout_s : a run taking longer is stopped and recorded as ``timeout``.
    keep_run_files : write each run's folder ``runs/<key>/`` (summary.json, trace.csv, ...).
    max_runs : the most runs the campaign may hold (default :data:`MAX_RUNS`; None: no bound).

    Before the store is opened and any run starts, the campaign's size, every run's recipe,
    the response against the backend's summary keys and every distinct variant's plan against
    ``machine:`` are checked (:func:`check_size`, :func:`check_runs`, :func:`check_response`):
    a bad one is exit 2 and nothing runs.

    SIGTERM (in the main thread) stops the campaign: its running runs are stopped (a hardware run
    feed-holds its machine first) and recorded as failed (:data:`STOPPED_ERROR`), ``results.csv``
    is written for the runs done, and :class:`~finplan.errors.Terminated` (exit 143) is raised; the
    same call resumes it.  Ctrl-C does the same and raises :class:`~finplan.errors.Interrupted`
    (exit 130).  When the campaign ends, however it ends, the temporary run folders its stopped and
    timed-out runs left in ``runs/`` are removed.
    """
    with _sigterm_raises():
        return _run_campaign(recipe, folder, backend, jobs=jobs, executor=executor, scheduler=scheduler,
                             restart=restart, timeout_s=timeout_s, execute=execute, port=port, plot=plot,
                             keep_run_files=keep_run_files, planner=planner, start_method=start_method,
                             progress=progress, extra=extra, max_runs=max_runs)


def _run_campaign(recipe: "Recipe", folder: str | Path, backend: BackendRef, *, jobs: int, executor: str,
                  scheduler: str | None, restart: bool, timeout_s: float | None, execute: bool,
                  port: str | None, plot: bool, keep_run_files: bool, planner: Planner | None,
                  start_method: str | None, progress: Callable[[ProgressEvent], None] | None,
                  extra: Mapping[str, Any] | None, max_runs: int | None) -> CampaignResult:
    from .executors import make_executor

    t0 = time.perf_counter()
    folder = Path(folder)
    design = _plan_runs(recipe, max_runs)
    be = resolve_backend(backend)  # fails here (exit 2) for an unknown or broken backend
    name = _backend_name(backend if isinstance(backend, str) else be)
    ex = make_executor(executor, jobs=jobs, scheduler=scheduler, start_method=start_method) \
        if executor == "local" else None

    def prestart() -> None:  # the workers start and warm up while the runs' paths are planned and checked
        # (no run is sent to them before every check passed; none start for a folder the store cannot be
        # written in: that campaign is refused when its store is opened)
        if ex is not None and _warms_ahead(be, port) and _writable(folder):
            ex.prestart(backend, len(design.runs))

    try:
        check_response(recipe, design, be, name)
        # every run's recipe and every distinct plan, before the store is opened and anything runs; a bad
        # level or response is refused before any worker starts
        check_runs(recipe, design, be, plans=True, planner=planner, before_plans=prestart)
        return _run_checked(recipe, folder, backend, be, name, design, ex, t0, jobs=jobs, executor=executor,
                            scheduler=scheduler, restart=restart, timeout_s=timeout_s, execute=execute, port=port,
                            plot=plot, keep_run_files=keep_run_files, planner=planner, start_method=start_method,
                            progress=progress, extra=extra)
    except BaseException:
        if ex is not None:
            ex.close(kill=True)
        raise


def _writable(folder: Path) -> bool:
    """Whether this process may write in ``folder``, or create it (in its nearest existing parent), and the
    folder is one a campaign may use (:func:`~finplan.campaign.folders.check_campaign_folder`; the store
    raises its error later, in its turn)."""
    import os

    from .folders import check_campaign_folder

    try:
        check_campaign_folder(folder)
    except FinplanError:
        return False
    p = Path(os.path.abspath(folder))
    while not p.exists() and p.parent != p:
        p = p.parent
    return p.is_dir() and os.access(p, os.W_OK | os.X_OK)


def _warms_ahead(be: Any, port: str | None) -> bool:
    """Whether the local pool's workers may start and warm up for backend ``be`` before the runs are checked:
    for a backend that moves no hardware (one that does runs one run at a time, watched; its warm-up waits
    until every check, ``--execute`` among them, has passed)."""
    if getattr(be, "capabilities", None) is None:
        return False
    from ..backends import effective_capabilities
    from ..backends.base import RunOptions

    try:
        return not effective_capabilities(be, RunOptions(port=port)).moves_hardware
    except Exception:  # noqa: BLE001 - the check after the runs' checks says what is wrong
        return False


def _run_checked(recipe: "Recipe", folder: Path, backend: BackendRef, be: Any, name: str, design: CampaignDesign,
                 ex: Any, t0: float, *, jobs: int, executor: str, scheduler: str | None, restart: bool,
                 timeout_s: float | None, execute: bool, port: str | None, plot: bool, keep_run_files: bool,
                 planner: Planner | None, start_method: str | None,
                 progress: Callable[[ProgressEvent], None] | None, extra: Mapping[str, Any] | None) -> CampaignResult:
    """:func:`_run_campaign` once every run has been checked: the store opened, the runs run (on ``ex``, the
    local pool made ahead, or an executor made here), the results written."""
    from .executors import make_executor
    from .folders import clean_stages
    from .store import CampaignStore

    if planner is None and executor != "inline":  # the workers plan again in their own processes
        from .plans import clear_plans

        clear_plans()
    if getattr(be, "capabilities", None) is not None:
        from ..backends import effective_capabilities
        from ..backends.base import RunOptions

        if effective_capabilities(be, RunOptions(port=port)).moves_hardware:
            if not execute:
                raise InputError(f"backend '{name}' moves real hardware: add --execute to run the campaign")
            if jobs > 1 or executor == "dask":
                raise InputError(f"backend '{name}' moves real hardware: its runs go one at a time "
                                 f"(--jobs 1, --executor local), got --jobs {jobs} --executor {executor}")
    version = str(getattr(be, "version", "") or "")
    fp = campaign_fingerprint(recipe, design, name, version)
    meta = {"backend": name, "backend_version": version, "array": design.array, "response": design.response,
            "goal": design.goal,
            "recipe_yaml": recipe.to_yaml()}
    with CampaignStore(folder, fp, restart=restart, meta=meta, source=recipe.source) as store:
        store.add_runs(design.runs)
        done = store.done_keys()
        todo = [r for r in design.runs if r.key not in done]
        total = len(design.runs)
        finished = len(done)
        if progress:
            for r in design.runs:
                if r.key in done:
                    progress(ProgressEvent(finished, total, r.key, "done", None, None, skipped=True))
        tasks = [RunTask(r.key, recipe, r.overrides, backend, str(folder / "runs" / r.key) if keep_run_files else None,
                         design.response, execute, port, plot, dict(extra or {}), planner, True) for r in todo]
        executed = 0
        try:
            try:
                if ex is None and tasks:
                    ex = make_executor(executor, jobs=jobs, scheduler=scheduler, start_method=start_method)
                if ex is not None:
                    with ex:  # closed (its workers stopped) on the way out, however the runs end
                        for outcome in ex.run(tasks, timeout_s=timeout_s, on_start=store.mark_running):
                            store.finish(outcome.key, outcome.status, outcome.summary, outcome.error,
                                         outcome.wall_s)
                            finished += outcome.status == "done"
                            executed += 1
                            if progress:
                                progress(ProgressEvent(finished, total, outcome.key, outcome.status,
                                                       outcome.wall_s, outcome.error))
                runs = tuple(store.runs())
                results_csv, runs_csv = write_results(folder, design, runs)
            finally:  # no worker writes any more (stopped, or the pool closed): their temporary folders go
                if keep_run_files:
                    clean_stages(folder / "runs")
        except KeyboardInterrupt as exc:  # SIGTERM (_CampaignTerminated), Ctrl-C, or a hardware run's own stop
            # the executor stopped the workers on its way out (a hardware run feed-held its machine); the
            # store's own record says which runs had begun (the signal may come between two statements here)
            terminated = isinstance(exc, Terminated)
            why = "terminated (SIGTERM)" if terminated else "interrupted (Ctrl-C)"
            with _sigint_ignored():  # a second Ctrl-C cannot cut the record short
                running = [r.key for r in store.runs() if r.status == "running"]
                for key in running:
                    store.finish(key, "failed", None, stopped_error(why), None)
                finished = len(store.done_keys())
                with contextlib.suppress(FinplanError):
                    write_results(folder, design, tuple(store.runs()))
            stopped = f", run {', '.join(running)} stopped" if running else ""
            said = "" if type(exc) in (KeyboardInterrupt, _CampaignTerminated) else f"{exc}; "
            kind = Terminated if terminated else Interrupted
            raise kind(f"{said}{why}: the campaign stopped with {finished} of {total} runs done{stopped}; "
                       f"run the same command again to resume it") from None
    return CampaignResult(folder, design, runs, results_csv, runs_csv, executed, total - len(todo),
                          time.perf_counter() - t0)
