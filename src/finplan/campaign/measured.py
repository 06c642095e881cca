"""Campaigns whose response a person measures (``experiment.source: measured``).

``taguchi run`` executes the next run on the backend (usually one that moves
hardware), commits it, then waits for its measurement: ``ask`` (the CLI's
prompt on a terminal) gives the values, or, without ``ask``, the campaign
stops and the values are given later with :func:`record` (``finplan taguchi
record``) or :func:`import_csv`.  Running the same command again goes on
where it stopped: runs done are never repeated unless named in ``rerun``
(their old record is kept in the store's ``run_history``).

What to measure is ``experiment.measure`` (name -> ``{min, max, note}``;
default: the experiment's response with ``min: 0``); each name's unit is its
suffix (``ra_um`` -> µm) and a value typed with another unit is refused.
Every entry is kept with who entered it (``getpass.getuser()``) and when
(UTC); a correction (``correct=True``) is a new entry beside the original.

>>> res = run_measured(recipe, "out/l9", "gcode", execute=True, port="tcp://cnc:23")   # doctest: +SKIP
>>> res.waiting                                                                       # doctest: +SKIP
'1'
>>> record("out/l9", "1", ["ra_um=3.42"])                                            # doctest: +SKIP
"""

from __future__ import annotations

import csv
import getpass
import json
import math
import re
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable, Mapping, Sequence

from ..errors import DataError, InputError, Terminated
from ..jsonio import json_text
from .store import STORE_NAME, CampaignStore, StoredRun, open_store

if TYPE_CHECKING:  # pragma: no cover
    from ..recipe import Recipe

__all__ = ["ResponseSpec", "MeasureRequest", "MeasuredResult", "responses_of", "parse_value", "run_measured",
           "record", "import_csv", "status", "write_tables"]

#: name suffix -> (unit shown, spellings accepted after a value)
UNITS: dict[str, tuple[str, tuple[str, ...]]] = {
    "um": ("µm", ("um", "µm", "μm", "micron", "microns")),
    "nm": ("nm", ("nm",)),
    "mm": ("mm", ("mm",)),
    "n": ("N", ("n",)),
    "s": ("s", ("s",)),
    "deg": ("deg", ("deg", "°")),
    "rad": ("rad", ("rad",)),
    "pct": ("%", ("%", "pct")),
    "g": ("g", ("g",)),
    "mg": ("mg", ("mg",)),
    "mm3": ("mm³", ("mm3", "mm³", "mm^3")),
}

_NUMBER = re.compile(r"^\s*([-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*$")


@dataclass(frozen=True)
class ResponseSpec:
    """One measured response: its name, unit (from the suffix, '' when it has none), range and a note."""

    name: str
    unit: str
    min: float | None = None
    max: float | None = None
    note: str = ""

    @property
    def suffix(self) -> str:
        return self.name.rsplit("_", 1)[1].lower() if "_" in self.name else ""

    def describe(self) -> str:
        rng = ""
        if self.min is not None or self.max is not None:
            lo = "" if self.min is None else f"{self.min:g}"
            hi = "" if self.max is None else f"{self.max:g}"
            rng = f" [{lo} .. {hi}]"
        unit = f" in {self.unit}" if self.unit else ""
        return f"{self.name}{unit}{rng}" + (f": {self.note}" if self.note else "")

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "unit": self.unit, "min": self.min, "max": self.max, "note": self.note}


def _unit_of(name: str) -> str:
    suffix = name.rsplit("_", 1)[1].lower() if "_" in name else ""
    return UNITS[suffix][0] if suffix in UNITS else ""


def responses_of(experiment: Any) -> tuple[ResponseSpec, ...]:
    """The measured responses of an experiment spec; the analysed response always among them."""
    raw = dict(getattr(experiment, "measure", None) or {})
    response = experiment.response
    if response not in raw:
        raw = {response: {"min": 0.0}, **raw}
    out = []
    for name, spec in raw.items():
        spec = spec or {}
        if not isinstance(spec, Mapping):
            raise InputError(f"experiment.measure.{name}: must be a mapping of min, max, note; got {spec!r}")
        unknown = sorted(set(spec) - {"min", "max", "note"})
        if unknown:
            raise InputError(f"experiment.measure.{name}: unknown key '{unknown[0]}' (known: min, max, note)")
        lo, hi = spec.get("min"), spec.get("max")
        for what, v in (("min", lo), ("max", hi)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)):
                raise InputError(f"experiment.measure.{name}.{what}: must be a finite number, got {v!r}")
        if lo is not None and hi is not None and lo >= hi:
            raise InputError(f"experiment.measure.{name}: min {lo:g} must be below max {hi:g}")
        out.append(ResponseSpec(str(name), _unit_of(str(name)), None if lo is None else float(lo),
                                None if hi is None else float(hi), str(spec.get("note", ""))))
    return tuple(out)


def parse_value(spec: ResponseSpec, text: str) -> float:
    """The value of ``text`` (``"3.42"``, ``"3.42 um"``) for ``spec``; InputError for a value that is no
    number, has another unit than the name's, or is outside the range."""
    m = _NUMBER.match(str(text))
    if m is None:
        raise InputError(f"{spec.name}: '{text}' is not a number")
    value, unit = float(m.group(1)), m.group(2)
    if unit:
        accepted = UNITS.get(spec.suffix, ("", ()))[1]
        if unit.lower() not in accepted and unit not in accepted:
            want = f"in {spec.unit} (the name's suffix _{spec.suffix})" if spec.unit else "without a unit"
            raise InputError(f"{spec.name}: '{text}' has unit '{unit}'; {spec.name} is measured {want}")
    if not math.isfinite(value):
        raise InputError(f"{spec.name}: '{text}' is not a finite number")
    if spec.min is not None and value < spec.min:
        raise InputError(f"{spec.name}: {value:g} is below its minimum {spec.min:g}")
    if spec.max is not None and value > spec.max:
        raise InputError(f"{spec.name}: {value:g} is above its maximum {spec.max:g}")
    return value


@dataclass(frozen=True)
class MeasureRequest:
    """What the operator is asked for: the run, its levels, what to measure."""

    key: str
    row: int
    replicate: int
    noise: int
    levels: dict[str, str]
    responses: tuple[ResponseSpec, ...]
    missing: tuple[str, ...]


@dataclass(frozen=True)
class MeasuredResult:
    """A measured campaign after this call: ``waiting`` names the run whose measurement is awaited
    (None when all runs are measured), ``failed`` a run that failed (the campaign stopped there)."""

    folder: Path
    design: Any
    status: dict[str, Any]
    executed: int
    waiting: str | None
    failed: StoredRun | None
    results_csv: Path
    wall_s: float

    @property
    def complete(self) -> bool:
        return self.waiting is None and self.failed is None and self.status["next"] is None


# --- the store's view -----------------------------------------------------------------------------


def _responses_from_store(store: CampaignStore) -> tuple[ResponseSpec, ...]:
    text = store.meta_value("measure")
    if store.meta_value("experiment_source") != "measured" or not text:
        raise InputError(f"{store.path}: this campaign's responses come from its backend "
                         f"(experiment.source: backend); there is nothing to record")
    return tuple(ResponseSpec(**d) for d in json.loads(text))


def _in_order(store: CampaignStore, runs: Sequence[StoredRun]) -> list[StoredRun]:
    """The runs in the order they are done: the design's (randomised) run order, then campaign order."""
    text = store.meta_value("run_order")
    order = json.loads(text) if text else []
    return sorted(runs, key=lambda r: (order[r.row - 1] if 0 < r.row <= len(order) else r.row, r.seq))


def _key_out(key: str) -> Any:
    return int(key) if key.isdigit() else key


def _status(store: CampaignStore, responses: Sequence[ResponseSpec]) -> dict[str, Any]:
    runs = _in_order(store, store.runs())
    values = store.current_values()
    names = [r.name for r in responses]
    done = [r for r in runs if r.status == "done"]
    measured = [r for r in done if all(n in values.get(r.key, {}) for n in names)]
    pending = [r for r in done if r not in measured]
    nxt = next((r for r in runs if r.status != "done"), None)
    return {"runs": len(runs), "done": len(done), "measured": len(measured),
            "pending": [_key_out(r.key) for r in pending],
            "next": None if nxt is None else _key_out(nxt.key),
            "failed": [_key_out(r.key) for r in runs if r.status in ("failed", "timeout")],
            "responses": [r.to_dict() for r in responses],
            "reruns": len(store.history())}


def status(folder: str | Path) -> dict[str, Any]:
    """``taguchi status``: keys ``runs``, ``done``, ``measured``, ``pending`` (runs done, not yet measured),
    ``next`` (the next run to set up, or None), ``failed``, ``responses``, ``reruns``."""
    with open_store(folder) as store:
        return _status(store, _responses_from_store(store))


def _resolve_key(store: CampaignStore, run: str, replicate: int | None) -> str:
    run = str(run).strip()
    keys = [r.key for r in store.runs()]
    if replicate is not None:
        if "." in run:
            raise InputError(f"run {run}: give the design row with --replicate (e.g. {run.split('.')[0]} "
                             f"--replicate {replicate}), or the run key {run} alone")
        key = f"{run}.{replicate}"
        if key not in keys:
            if run in keys and replicate == 1:
                return run
            raise InputError(f"{store.folder}: run {run} replicate {replicate} does not exist in this campaign "
                             f"(runs: {keys[0]} to {keys[-1]})")
        return key
    if run not in keys and f"{run}.1" in keys:
        n = sum(1 for k in keys if k.split(".")[0] == run)
        raise InputError(f"run {run} has {n} replicates: add --replicate N (1 to {n}) or give the key {run}.N")
    return run


def _parse_items(items: Iterable[str], responses: Sequence[ResponseSpec]) -> dict[str, tuple[float, str]]:
    by_name = {r.name: r for r in responses}
    out: dict[str, tuple[float, str]] = {}
    for item in items:
        name, eq, text = str(item).partition("=")
        name = name.strip()
        if not eq or not name:
            raise InputError(f"'{item}': give a measurement as NAME=VALUE, e.g. {responses[0].name}=3.42")
        if name not in by_name:
            raise InputError(f"'{name}' is not a measured response of this campaign (measured: "
                             f"{', '.join(by_name)})")
        if name in out:
            raise InputError(f"{name} given twice")
        out[name] = (parse_value(by_name[name], text), text.strip())
    if not out:
        raise InputError(f"no measurement given: add NAME=VALUE, e.g. {responses[0].name}=3.42")
    return out


def _user() -> str:
    try:
        return getpass.getuser()
    except Exception:  # noqa: BLE001 - no login name (a container without USER): recorded as such
        return "unknown"


def record(folder: str | Path, run: str, items: Sequence[str], *, replicate: int | None = None,
           correct: bool = False, user: str | None = None, how: str = "record") -> list[Any]:
    """``taguchi record DIR RUN NAME=VALUE...``: enter measured values of one run (one transaction).

    Refused (InputError, nothing written): a run that does not exist or is not done, a name that is not
    measured, a value of the wrong type, unit or range, a value already entered without ``correct``.
    Returns the :class:`~finplan.campaign.store.Measurement` entries written; the tables are rewritten.
    """
    with open_store(folder) as store:
        responses = _responses_from_store(store)
        key = _resolve_key(store, run, replicate)
        values = _parse_items(items, responses)
        out = store.add_measurements([(key, values)], user=user or _user(), how=how, correct=correct)
        _write_store_tables(store, responses)
    return out


def import_csv(folder: str | Path, path: str | Path, *, correct: bool = False, user: str | None = None) -> list[Any]:
    """``taguchi record DIR --from FILE.csv``: measurements from a CSV, all or nothing.

    Columns: ``run`` (a run key, ``7`` or ``7.2``), optionally ``replicate``, one column per measured
    response (an empty cell is skipped), and optionally factor columns, which must hold the store's
    levels of that run (else the file is of another design and is refused).
    """
    from ..fileio import read_text

    text = read_text(path, "measurements CSV")
    rows = list(csv.DictReader(text.splitlines()))
    if not rows:
        raise DataError(f"{path}: no rows of measurements")
    header = [h.strip() for h in (rows[0].keys())]
    if "run" not in header:
        raise DataError(f"{path}: needs a 'run' column (has: {', '.join(header)})")
    with open_store(folder) as store:
        responses = _responses_from_store(store)
        names = {r.name for r in responses}
        have = [h for h in header if h in names]
        if not have:
            raise DataError(f"{path}: no column of a measured response ({', '.join(sorted(names))}); "
                            f"has: {', '.join(header)}")
        by_key = {r.key: r for r in store.runs()}
        factors = {f for r in by_key.values() for f in r.levels}
        entries: list[tuple[str, dict[str, tuple[float, str]]]] = []
        for line, row in enumerate(rows, start=2):
            row = {str(k).strip(): ("" if v is None else str(v).strip()) for k, v in row.items()}
            rep = row.get("replicate") or None
            try:
                key = _resolve_key(store, row["run"], int(rep) if rep else None)
                if key not in by_key:
                    raise InputError(f"run {key} does not exist in this campaign "
                                     f"(runs: {min(by_key, key=lambda k: by_key[k].seq)} to "
                                     f"{max(by_key, key=lambda k: by_key[k].seq)})")
                for f in sorted(factors & set(row)):
                    if row[f] and row[f] != by_key[key].levels.get(f):
                        raise InputError(f"{f} is '{row[f]}' but run {key} of {folder} ran at "
                                         f"'{by_key[key].levels.get(f)}': the file is of another design")
                items = [f"{n}={row[n]}" for n in have if row.get(n, "")]
                if items:
                    entries.append((key, _parse_items(items, responses)))
            except (InputError, ValueError) as exc:
                raise DataError(f"{path} line {line}: {exc}") from None
        try:
            out = store.add_measurements(entries, user=user or _user(), how="csv", correct=correct)
        except InputError as exc:
            raise type(exc)(f"{path}: {exc}; nothing recorded") from None
        _write_store_tables(store, responses)
    return out


# --- results ----------------------------------------------------------------------------------------


def write_tables(folder: Path, design: Any, store: CampaignStore) -> Path:
    """results.csv / runs.csv with the measured values, and measurements.csv (every entry)."""
    from .runner import write_results

    values = store.current_values()
    runs = []
    for r in store.runs():  # the response is the measured value only (never a backend's key of that name)
        summary = {k: v for k, v in (r.summary or {}).items() if k != design.response}
        runs.append(replace(r, summary={**summary, **values.get(r.key, {})}) if r.status == "done" else r)
    results_csv, _ = write_results(folder, design, runs)
    _write_measurements_csv(folder, store)
    return results_csv


def _write_measurements_csv(folder: Path, store: CampaignStore) -> None:
    import io

    from ..fileio import write_text_atomic

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["id", "run", "attempt", "name", "value", "entered", "user", "entered_utc", "how", "corrects"])
    for m in store.measurements():
        w.writerow([m.id, m.key, m.attempt, m.name, repr(m.value), m.entered, m.user, m.entered_utc, m.how,
                    "" if m.corrects is None else m.corrects])
    write_text_atomic(Path(folder) / "measurements.csv", buf.getvalue())


def _stored_recipe(store: CampaignStore, base_dir: "str | Path") -> "Recipe":
    """The recipe kept in the store's ``recipe_yaml``, read through finplan.yamlio's bounded loader.

    The store is a file on disk like any input: a recipe text edited into an alias bomb, a deep
    nesting or a duplicate key is refused as one DataError line (exit 2), never expanded.
    """
    from ..recipe import recipe_from_dict
    from ..yamlio import load_yaml

    source = f"{store.path}: recipe_yaml"
    data = load_yaml(store.meta_value("recipe_yaml") or "", source, DataError).data
    if not isinstance(data, Mapping):
        raise DataError(f"{source}: the stored recipe is not a mapping")
    return recipe_from_dict(data, base_dir, store.meta_value("source") or str(store.path))


def _write_store_tables(store: CampaignStore, responses: Sequence[ResponseSpec]) -> None:
    """Rewrite the tables after a record: the design comes from the recipe kept in the store."""
    from .runner import design_campaign

    try:
        recipe = _stored_recipe(store, store.folder)
        design = design_campaign(recipe)
    except Exception:  # noqa: BLE001 - the measurements are stored; the tables follow on the next run
        _write_measurements_csv(store.folder, store)
        return
    write_tables(store.folder, design, store)


# --- the campaign -----------------------------------------------------------------------------------


def _archive_run_folder(folder: Path, key: str, attempt: int) -> None:
    d = folder / "runs" / key
    if d.exists():
        target = folder / "runs" / f"{key}~{attempt}"
        n = 0
        while target.exists():
            n += 1
            target = folder / "runs" / f"{key}~{attempt}.{n}"
        d.rename(target)


def _execute_run(store: CampaignStore, todo: StoredRun, recipe: "Recipe", backend: Any, folder: Path, *,
                 execute: bool, port: str | None, extra: Mapping[str, Any] | None, timeout_s: float | None,
                 keep_run_files: bool, planner: Any = None) -> tuple[str, str | None, float]:
    """Run one run on the backend; its record is committed before this returns: (status, error, wall_s)."""
    from .runner import _describe, _plain
    from .single import run_recipe

    store.mark_running(todo.key)
    run_dir = folder / "runs" / todo.key if keep_run_files else None
    t1 = time.perf_counter()
    try:
        out = run_recipe(recipe.with_overrides(todo.overrides), backend, run_dir, execute=execute,
                         port=port, extra=extra, timeout_s=timeout_s, planner=planner)
    except InputError as exc:  # refused before anything moved (a limit): recorded, and reported (exit 2)
        store.finish(todo.key, "failed", None, _describe(exc), time.perf_counter() - t1)
        raise
    except Exception as exc:  # noqa: BLE001 - recorded; the campaign stops at a failed run
        err = _describe(exc)
        store.finish(todo.key, "failed", None, err, time.perf_counter() - t1)
        return "failed", err, time.perf_counter() - t1
    store.finish(todo.key, "done", _plain(out.result.summary), None, time.perf_counter() - t1)
    return "done", None, time.perf_counter() - t1


def _terminable(fn: Callable[..., Any]) -> Callable[..., Any]:
    """SIGTERM during ``fn`` (a run between two hardware runs, the prompt) is one ``Error:`` line and exit
    143 (:class:`~finplan.errors.Terminated`), not Python's silent exit -15; what is recorded stays, the
    same call goes on (see :func:`finplan.campaign.runner._sigterm_raises`).  A hardware run handles
    SIGTERM itself (feed hold, program stop) while it runs."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        from .runner import _CampaignTerminated, _sigterm_raises

        try:
            with _sigterm_raises():
                return fn(*args, **kwargs)
        except _CampaignTerminated:
            raise Terminated("terminated (SIGTERM): the campaign stopped; what it recorded stays: run the same "
                             "command again to go on") from None

    return wrapper


@_terminable
def run_measured(recipe: "Recipe", folder: str | Path, backend: Any = "sim", *, execute: bool = False,
                 port: str | None = None, restart: bool = False, rerun: Sequence[str] = (),
                 ask: Callable[[MeasureRequest], Mapping[str, str] | None] | None = None,
                 progress: Callable[[Any], None] | None = None, extra: Mapping[str, Any] | None = None,
                 keep_run_files: bool = True, timeout_s: float | None = None,
                 max_runs: int | None = None) -> MeasuredResult:
    """Run (or go on with) a measured campaign, one run at a time; see the module docstring.

    ask : called with a :class:`MeasureRequest` after each run (and for a run found unmeasured); returns
        name -> text as typed (checked by :func:`parse_value`), or None to stop.  Without it the campaign
        stops at the first run waiting for its measurement.
    rerun : run keys to run again (done before: the old record is kept in the store's history).
    max_runs : stop after executing this many runs (None: go on while measurements come).
    """
    from .runner import ProgressEvent, campaign_fingerprint, check_runs, design_campaign
    from .single import resolve_backend

    t0 = time.perf_counter()
    folder = Path(folder)
    exp = recipe.experiment
    if exp is None:
        raise InputError(f"{recipe.source}: has no experiment: section (array, response, goal, factors)")
    responses = responses_of(exp)
    design = design_campaign(recipe)
    be = resolve_backend(backend)
    check_runs(recipe, design, be, plans=True)  # every variant's plan too, before the first part is set up
    name = backend if isinstance(backend, str) else str(getattr(be, "name", type(be).__name__))
    if getattr(be, "capabilities", None) is not None:
        from ..backends import effective_capabilities
        from ..backends.base import RunOptions

        if effective_capabilities(be, RunOptions(port=port)).moves_hardware and not execute:
            raise InputError(f"backend '{name}' moves real hardware: add --execute to run the campaign")
    keys = {r.key for r in design.runs}
    for k in rerun:
        if str(k) not in keys:
            raise InputError(f"--rerun {k}: no such run in this campaign (runs: {design.runs[0].key} to "
                             f"{design.runs[-1].key})")
    version = str(getattr(be, "version", "") or "")
    fp = campaign_fingerprint(recipe, design, name, version)
    meta = {"backend": name, "backend_version": version, "array": design.array, "response": design.response,
            "goal": design.goal, "recipe_yaml": recipe.to_yaml(), "experiment_source": "measured",
            "measure": json_text([r.to_dict() for r in responses]),
            "run_order": json_text([int(k) for k in design.design.order])}
    names = [r.name for r in responses]

    def _execute(store: CampaignStore, todo: StoredRun) -> tuple[str, str | None, float]:
        return _execute_run(store, todo, recipe, backend, folder, execute=execute, port=port, extra=extra,
                            timeout_s=timeout_s, keep_run_files=keep_run_files)

    executed = 0
    waiting: str | None = None
    failed: StoredRun | None = None
    with CampaignStore(folder, fp, restart=restart, meta=meta, source=recipe.source) as store:
        store.add_runs(design.runs)
        cut = [r for r in store.runs() if r.status == "running" and r.key not in {str(k) for k in rerun}]
        if cut:
            raise InputError(f"{folder}: run {cut[0].key} was interrupted while it ran (attempt {cut[0].attempts}); "
                             f"check the part and the machine, then run it again with --rerun {cut[0].key}")
        forced: list[str] = []
        for k in rerun:
            old = store.run(str(k))
            if old is not None and old.status != "pending":
                store.rerun(old.key)
                _archive_run_folder(folder, old.key, old.attempts)
            forced.append(str(k))
        total = len(design.runs)
        while True:
            runs = _in_order(store, store.runs())
            values = store.current_values()
            if forced:  # a re-run asked for goes first, before the measurements waiting
                key = forced.pop(0)
                todo = next(r for r in runs if r.key == key)
                executed += 1
                st, err, wall = _execute(store, todo)
                write_tables(folder, design, store)
                if progress:
                    progress(ProgressEvent(sum(1 for r in store.runs() if r.status == "done"), total, todo.key,
                                           st, wall, err))
                if st != "done":
                    failed = store.run(key)
                    break
                continue
            unmeasured = [r for r in runs if r.status == "done" and not all(n in values.get(r.key, {}) for n in names)]
            if unmeasured:
                r = unmeasured[0]
                missing = tuple(n for n in names if n not in values.get(r.key, {}))
                answer = ask(MeasureRequest(r.key, r.row, r.replicate, r.noise, dict(r.levels), responses,
                                            missing)) if ask is not None else None
                if not answer:
                    waiting = r.key
                    break
                try:
                    store.add_measurements([(r.key, _parse_items([f"{k}={v}" for k, v in answer.items()],
                                                                 responses))], user=_user(), how="prompt")
                except InputError:
                    # recorded meanwhile from another terminal (taguchi record): that entry stands
                    if not set(answer) & set(store.current_values().get(r.key, {})):
                        raise
                write_tables(folder, design, store)
                continue
            bad = next((r for r in runs if r.status in ("failed", "timeout") and executed > 0), None)
            if bad is not None:
                failed = bad
                break
            todo = next((r for r in runs if r.status != "done"), None)
            if todo is None or (max_runs is not None and executed >= max_runs):
                break
            st, err, wall = _execute(store, todo)
            executed += 1
            write_tables(folder, design, store)
            if progress:
                progress(ProgressEvent(sum(1 for r in store.runs() if r.status == "done"), total, todo.key,
                                       st, wall, err))
        results_csv = write_tables(folder, design, store)
        st = _status(store, responses)
    return MeasuredResult(folder, design, st, executed, waiting, failed, results_csv, time.perf_counter() - t0)


# --- confirmation ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ConfirmationResult:
    """Confirmation runs at the predicted optimum (``kind`` ``optimum``) or worst combination (``worst``).

    setting : factor -> level label; predicted_sn : the analysis' prediction [dB]; ci_low, ci_high :
    its confirmation interval for the S/N of ``n`` runs (Ross eq. 7-5 with r = 1: one S/N), None without
    error variance; values : the responses measured so far; observed_sn : their S/N (None until all ``n``
    are in); inside : observed_sn within [ci_low, ci_high] (None until known).
    """

    kind: str
    setting: dict[str, str]
    n: int
    predicted_sn: float
    ci_low: float | None
    ci_high: float | None
    values: tuple[float, ...]
    observed_sn: float | None
    inside: bool | None

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "setting": dict(self.setting), "n": self.n, "predicted_sn": self.predicted_sn,
                "ci_low": self.ci_low, "ci_high": self.ci_high, "values": list(self.values),
                "observed_sn": self.observed_sn, "inside": self.inside}


@dataclass(frozen=True)
class ConfirmOutcome:
    folder: Path
    results: tuple[ConfirmationResult, ...]
    executed: int
    waiting: str | None
    failed: StoredRun | None

    @property
    def complete(self) -> bool:
        return self.waiting is None and self.failed is None and all(r.observed_sn is not None for r in self.results)


def _setting_overrides(design: Any, setting: Mapping[str, str], condition: int) -> tuple[dict[str, str], dict]:
    """Levels and recipe overrides of a level combination (factor -> label) under a noise condition."""
    levels: dict[str, str] = {}
    overrides: dict[str, Any] = {}
    for f in design.factors:
        label = setting[f.name]
        levels[f.name] = label
        overrides.update(f.overrides(f.levels.index(label) + 1))
    if design.noise_factors:
        nl = design.design.noise_levels(condition)
        for f in design.noise_factors:
            levels[f.name] = f.levels[nl[f.name] - 1]
            overrides.update(f.overrides(nl[f.name]))
    return levels, overrides


@_terminable
def confirm_campaign(recipe: "Recipe", folder: str | Path, backend: Any = "sim", n: int = 3, *,
                     worst: bool = False, execute: bool = False, port: str | None = None, alpha: float = 0.05,
                     ask: Callable[[MeasureRequest], Mapping[str, str] | None] | None = None,
                     progress: Callable[[Any], None] | None = None, extra: Mapping[str, Any] | None = None,
                     keep_run_files: bool = True, timeout_s: float | None = None,
                     planner: Any = None) -> ConfirmOutcome:
    """``taguchi run --confirm N``: after the campaign, run the predicted optimum (and with ``worst`` the
    worst combination) ``n`` times on the same backend and compare their S/N with the prediction's
    confidence interval.

    The analysis is that of ``taguchi analyze`` on the campaign's results (S/N, no pooling).  Confirmation
    runs are kept in the store (keys ``opt.i``, ``worst.i``; seed + i - 1; noise conditions in turn) and,
    for a measured campaign, wait for their measurements like the design's runs; a second call goes on.
    Writes ``DIR/confirmation.json``.
    """
    from ..doe.analysis import analyze, read_results
    from ..doe.predict import best_levels, confirm_runs, predict
    from ..doe.snr import sn_ratio
    from ..jsonio import write_json_atomic
    from .runner import campaign_fingerprint, check_runs, design_campaign
    from .single import resolve_backend
    from .store import PlannedRun

    folder = Path(folder)
    if n < 1:
        raise InputError(f"--confirm {n}: give the number of confirmation runs, at least 1")
    exp = recipe.experiment
    if exp is None:
        raise InputError(f"{recipe.source}: has no experiment: section (array, response, goal, factors)")
    measured = exp.source == "measured"
    responses = responses_of(exp) if measured else ()
    design = design_campaign(recipe)
    be = resolve_backend(backend)
    name = backend if isinstance(backend, str) else str(getattr(be, "name", type(be).__name__))
    if getattr(be, "capabilities", None) is not None:
        from ..backends import effective_capabilities
        from ..backends.base import RunOptions

        if effective_capabilities(be, RunOptions(port=port)).moves_hardware and not execute:
            raise InputError(f"backend '{name}' moves real hardware: add --execute to run the confirmation")
    version = str(getattr(be, "version", "") or "")
    fp = campaign_fingerprint(recipe, design, name, version)
    if not (folder / STORE_NAME).is_file():
        raise InputError(f"{folder}: no campaign store here: run the campaign (taguchi run) before --confirm")
    with CampaignStore(folder, fp, source=recipe.source,
                       meta={"backend": name, "backend_version": version}) as store:
        runs = store.runs()
        values = store.current_values()
        names = [r.name for r in responses]
        todo = [r.key for r in runs if r.status != "done" or (measured and not all(
            x in values.get(r.key, {}) for x in names))]
        if todo:
            raise InputError(f"{folder}: the campaign is not complete ({len(todo)} of {len(runs)} runs not "
                             f"done{' or not measured' if measured else ''}, first {todo[0]}): finish it "
                             f"(taguchi run) before --confirm")
        a = analyze(read_results(folder / "results.csv"), design.response_columns, design.goal,
                    factors=[f.name for f in design.factors], alpha=alpha)
        if a.sn is None:
            raise InputError(f"the S/N of goal '{design.goal}' cannot be computed for these results")
        tab = a.anova
        used = list(tab.used)
        dof_used = sum(tab.terms[t][0] for t in used)
        settings = [("opt", "optimum", dict(a.optimum))]
        if worst:
            settings.append(("worst", "worst", best_levels(a.sn, a.level_index, a.factors, a.levels, used, False)))
        n_noise = max(1, len({r.noise for r in runs}))
        planned = []
        for j, (tag, _, setting) in enumerate(settings):
            for i in range(1, n + 1):
                cond = (i - 1) % n_noise + 1
                levels, overrides = _setting_overrides(design, setting, cond)
                seed = int(overrides.get("seed", recipe.seed)) + (i - 1)
                overrides["seed"] = seed
                planned.append(PlannedRun(f"{tag}.{i}", 1_000_000 + j * 100_000 + i, 0, cond, i, seed, levels,
                                          overrides))
        from .runner import CampaignDesign

        check_runs(recipe, CampaignDesign(design.design, design.goal, tuple(planned)), be, plans=True,
                   planner=planner)
        store.add_runs(planned)
        executed, waiting, failed = 0, None, None
        for p in planned:
            r = store.run(p.key)
            if r.status != "done":
                st, err, wall = _execute_run(store, r, recipe, backend, folder, execute=execute, port=port,
                                             extra=extra, timeout_s=timeout_s, keep_run_files=keep_run_files,
                                             planner=planner)
                executed += 1
                if progress:
                    from .runner import ProgressEvent

                    progress(ProgressEvent(executed, len(planned), p.key, st, wall, err))
                if st != "done":
                    failed = store.run(p.key)
                    break
            if measured:
                have = store.current_values().get(p.key, {})
                missing = tuple(x for x in names if x not in have)
                if missing:
                    answer = ask(MeasureRequest(p.key, 0, p.replicate, p.noise, dict(p.levels), responses,
                                                missing)) if ask is not None else None
                    if not answer:
                        waiting = p.key
                        break
                    store.add_measurements([(p.key, _parse_items([f"{k}={v}" for k, v in answer.items()],
                                                                 responses))], user=_user(), how="prompt")
        values = store.current_values()
        conf_runs = {r.key: r for r in store.runs(confirmation=True)}
        out = []
        for tag, kind, setting in settings:
            pred = predict(a.sn, a.level_index, used, setting, ve=tab.error_ms, fe=tab.error_df,
                           dof_used=dof_used, alpha=alpha)
            vals = []
            for i in range(1, n + 1):
                r = conf_runs.get(f"{tag}.{i}")
                if r is None or r.status != "done":
                    continue
                v = (values.get(r.key, {}) if measured else (r.summary or {})).get(design.response)
                if v is not None and not (isinstance(v, float) and math.isnan(v)):
                    vals.append(float(v))
            if len(vals) == n:
                c = confirm_runs(sn_ratio(vals, design.goal, where="the confirmation runs"), vals, pred,
                                 ve=tab.error_ms, fe=tab.error_df, r=1, alpha=alpha)
                out.append(ConfirmationResult(kind, setting, n, float(pred.value), c.ci_low, c.ci_high,
                                              tuple(vals), c.observed, c.inside))
            else:
                from ..doe.predict import confidence_half_width

                hw = confidence_half_width(tab.error_ms, tab.error_df, pred.n_eff, alpha, r=1)
                out.append(ConfirmationResult(kind, setting, n, float(pred.value),
                                              None if hw is None else pred.value - hw,
                                              None if hw is None else pred.value + hw, tuple(vals), None, None))
        write_json_atomic(folder / "confirmation.json", {"response": design.response, "goal": design.goal,
                                                         "alpha": alpha, "runs": [x.to_dict() for x in out]})
        if measured:
            _write_measurements_csv(folder, store)
    return ConfirmOutcome(folder, tuple(out), executed, waiting, failed)


# --- run sheets --------------------------------------------------------------------------------------


def run_sheet(source: str | Path) -> str:
    """``taguchi sheet SOURCE``: the printable run sheet (HTML, A4) of a FACTORS.yaml, a recipe with an
    ``experiment:`` section, or a campaign folder (then with the values measured so far in their boxes)."""
    from ..doe.sheet import run_sheet_html

    p = Path(source)
    if p.is_dir():
        from .runner import design_campaign

        with open_store(p) as store:
            recipe = _stored_recipe(store, p)
            measured = store.meta_value("experiment_source") == "measured"
            values = store.current_values() if measured else {}
            runs = _in_order(store, store.runs())
            backend = store.meta_value("backend") or ""
        design = design_campaign(recipe)
        filled = {(r.row, r.noise, r.replicate): values[r.key] for r in runs if r.key in values}
        resp = responses_of(recipe.experiment) if measured else ()
        order = list(dict.fromkeys(r.row for r in runs))  # the order taguchi run takes them
        return run_sheet_html(design.design, title=f"Run sheet: {recipe.name}", measure=resp, values=filled,
                              notes=[f"campaign {p}", f"backend {backend}"], run_order=order)
    from ..doe.design import load_factor_file

    spec = load_factor_file(p)
    resp = responses_of(spec) if spec.source == "measured" or spec.measure else ()
    return run_sheet_html(spec.design(), title=f"Run sheet: {p.stem}", measure=resp, notes=[f"from {p}"])
