"""The crash-safe campaign store: one SQLite file in WAL mode in the campaign folder.

Every run has one row; a finished run (done, failed or timed out) is committed
before the next result is taken, with ``synchronous=FULL`` so a kill -9 or a
power cut after the commit cannot lose it.  The store remembers the
fingerprint of the campaign (resolved recipe, surface bytes, backend, design):
opening it for a different campaign is refused unless ``restart``.

Run status: ``pending`` -> ``running`` -> ``done`` | ``failed`` | ``timeout``.
A re-run skips ``done`` runs and runs the others again (``attempts`` counts).
"""

from __future__ import annotations

import functools
import json
import math
import os
import re
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, TypeVar

from ..errors import FileInputError, FinplanError, InputError, OutputPathError, WriteError

__all__ = ["CampaignStore", "PlannedRun", "StoredRun", "StoreMismatchError", "StoreDamagedError", "STORE_NAME",
           "fingerprint", "Measurement", "open_store", "store_error"]

STORE_NAME = "campaign.sqlite"
_SCHEMA_VERSION = "1"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS runs (
    key TEXT PRIMARY KEY,
    seq INTEGER NOT NULL,
    row INTEGER NOT NULL,
    noise INTEGER NOT NULL,
    replicate INTEGER NOT NULL,
    seed INTEGER NOT NULL,
    levels TEXT NOT NULL,
    overrides TEXT NOT NULL,
    status TEXT NOT NULL DEFAULT 'pending',
    summary TEXT,
    error TEXT,
    attempts INTEGER NOT NULL DEFAULT 0,
    wall_s REAL,
    started REAL,
    finished REAL
);
CREATE TABLE IF NOT EXISTS measurements (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    key TEXT NOT NULL,
    attempt INTEGER NOT NULL,
    name TEXT NOT NULL,
    value REAL NOT NULL,
    entered TEXT NOT NULL,
    user TEXT NOT NULL,
    entered_utc TEXT NOT NULL,
    how TEXT NOT NULL,
    corrects INTEGER
);
CREATE TABLE IF NOT EXISTS run_history (
    key TEXT NOT NULL,
    attempt INTEGER NOT NULL,
    status TEXT NOT NULL,
    summary TEXT,
    error TEXT,
    wall_s REAL,
    started REAL,
    finished REAL,
    archived_utc TEXT NOT NULL
);
"""


class StoreMismatchError(InputError):
    """The folder holds a store written for another recipe or design."""


class StoreDamagedError(FileInputError):
    """``campaign.sqlite`` is damaged (not a database, a malformed page, text that is not UTF-8, a row that
    does not decode): exit 2, the campaign is not started; move the file away to start again."""


#: SQLite result codes (``sqlite3.Error.sqlite_errorname``, Python 3.11) that mean a damaged store
_DAMAGED = ("SQLITE_CORRUPT", "SQLITE_NOTADB", "SQLITE_ERROR", "SQLITE_MISMATCH", "SQLITE_FORMAT")
#: ... and those that mean the folder cannot be written (permissions, a read-only file system)
_UNWRITABLE = ("SQLITE_READONLY", "SQLITE_CANTOPEN", "SQLITE_PERM", "SQLITE_AUTH")


def _fsize_hint() -> str:
    """``, the file size limit (ulimit -f) is N bytes`` when the process has one (SQLite says only I/O error)."""
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    except (ImportError, OSError, ValueError):  # pragma: no cover - not POSIX
        return ""
    return "" if soft == resource.RLIM_INFINITY else f"; the file size limit (ulimit -f) is {soft} bytes"


def store_error(path: str | os.PathLike[str], exc: BaseException, doing: str) -> FinplanError:
    """The one-line error for a failure of the store at ``path`` while ``doing`` (a verb phrase).

    A damaged store (see :class:`StoreDamagedError`; also a row whose JSON does not
    decode) is exit 2, and so is a store the folder does not let be written
    (:class:`~finplan.errors.OutputPathError`); a write that failed (disk full,
    file too large, I/O error) is :class:`~finplan.errors.WriteError` (exit 1):
    the runs committed before it are kept.
    """
    name = str(getattr(exc, "sqlite_errorname", "") or "")
    text = " ".join(str(exc).split())
    m = re.search(r"Could not decode to UTF-8 column '([^']*)'", text)
    if m:  # the message holds the undecodable bytes themselves: name the column only
        text = f"column '{m.group(1)}' holds text that is not UTF-8"
    if len(text) > 200:
        text = text[:200] + "..."
    if (m or isinstance(exc, (ValueError, TypeError, KeyError)) or name.startswith(_DAMAGED)
            or (not name and isinstance(exc, sqlite3.DatabaseError) and "malformed" in text)):
        return StoreDamagedError(f"{path}: campaign store is damaged ({text}); use another -o folder, or move "
                                 f"{Path(path).parent} away, to start the campaign again")
    if name.startswith(_UNWRITABLE):
        return OutputPathError(f"{path}: cannot {doing} ({text}): the campaign folder is not writable")
    hint = _fsize_hint() if name.startswith(("SQLITE_IOERR", "SQLITE_FULL")) or not name else ""
    return WriteError(f"{path}: cannot {doing} ({text}{hint}); the runs committed before are kept")


_F = TypeVar("_F", bound=Callable[..., Any])


def _mapped(doing: str, *, decode: bool = False) -> Callable[[_F], _F]:
    """Method decorator: a ``sqlite3.Error`` (and with ``decode`` a row that does not decode) becomes the one
    error of :func:`store_error`; an open transaction is rolled back first."""
    caught: tuple[type[BaseException], ...] = (sqlite3.Error,) + ((ValueError, TypeError, KeyError) if decode else ())

    def wrap(fn: _F) -> _F:
        @functools.wraps(fn)
        def inner(self: "CampaignStore", *args: Any, **kwargs: Any) -> Any:
            try:
                return fn(self, *args, **kwargs)
            except FinplanError:
                raise
            except caught as exc:
                self._rollback()
                raise store_error(self.path, exc, doing) from None
        return inner  # type: ignore[return-value]
    return wrap


@dataclass(frozen=True)
class PlannedRun:
    """One run of a campaign.

    key : its name in the store and folder (``"7"``, or ``"7.2"`` with several runs per row).
    seq : position in the campaign (0-based).
    row : design row (1-based, the ``run`` column of results.csv).
    noise : noise condition (1-based; 1 without noise factors).
    replicate : replicate within the noise condition (1-based).
    seed : the run's seed.
    levels : factor (and noise factor) -> level label.
    overrides : recipe key -> value applied to the recipe (``seed`` included).
    """

    key: str
    seq: int
    row: int
    noise: int
    replicate: int
    seed: int
    levels: dict[str, str]
    overrides: dict[str, Any]


@dataclass(frozen=True)
class StoredRun(PlannedRun):
    """One run as the store holds it: the planned run and how it went."""

    status: str
    summary: dict[str, Any] | None
    error: str | None
    attempts: int
    wall_s: float | None


@dataclass(frozen=True)
class Measurement:
    """One entered value of a measured response.

    id : its row in the store; corrects : the id of the entry it corrects (None for a first entry).
    key : run key; attempt : the run's attempt it measures (a re-run starts a new attempt).
    entered : the text as typed; user, entered_utc (ISO 8601, UTC), how (prompt | record | csv).
    """

    id: int
    key: str
    attempt: int
    name: str
    value: float
    entered: str
    user: str
    entered_utc: str
    how: str
    corrects: int | None


def fingerprint(payload: Any) -> str:
    """sha256 of a canonical JSON text of ``payload``."""
    import hashlib

    text = json.dumps(payload, sort_keys=True, separators=(",", ":"), default=str, allow_nan=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _json_safe(summary: dict[str, Any]) -> str:
    # NaN is not JSON: store it as null (read back as NaN by runs_frame)
    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None if math.isnan(v) else ("inf" if v > 0 else "-inf")
        if hasattr(v, "item"):
            return clean(v.item())
        return v
    return json.dumps({str(k): clean(v) for k, v in summary.items()}, sort_keys=True)


class CampaignStore:
    """Open (or create) the store of a campaign folder.

    Parameters
    ----------
    folder : the campaign folder (created if missing).
    fingerprint : of the campaign being run; a store holding another one is
        refused with :class:`StoreMismatchError`, unless ``restart`` (then it
        is cleared first).
    meta : further facts kept with it (recipe text, backend, array...).
    """

    def __init__(self, folder: str | os.PathLike[str], fingerprint: str | None, *, restart: bool = False,
                 meta: dict[str, str] | None = None, source: str = "") -> None:
        from .folders import check_campaign_folder, clean_stages, discard_outputs, os_error

        self.folder = Path(folder)
        self.path = self.folder / STORE_NAME
        self.conn = None  # type: ignore[assignment]
        self._lock_fh = None
        if fingerprint is None:  # open_store: an existing store, no campaign lock (records go by transactions)
            if not self.path.is_file():
                raise FileInputError(f"{self.folder}: no campaign store here (run finplan taguchi run first)")
            self._connect()
            try:
                if self.meta_value("fingerprint") is None:
                    raise FileInputError(f"{self.path}: not a finplan campaign store (no campaign in it)")
            except BaseException:
                self.close()
                raise
            return
        check_campaign_folder(self.folder)  # new, empty or a campaign's: nothing of someone else's is overwritten
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise os_error(self.folder, "cannot create the campaign folder", exc) from None
        self._lock_fh = self._lock()
        try:
            self._connect()
            had_campaign = self.meta_value("fingerprint") is not None
            self._adopt(fingerprint, restart, meta or {}, source)
        except BaseException:
            self.close()
            raise
        clean_stages(self.folder / "runs")  # temporary run folders of a campaign killed mid-run
        if restart and had_campaign:  # the discarded runs' folders and tables would sit beside the new ones
            discard_outputs(self.folder)

    def _connect(self) -> None:
        try:
            self.conn = sqlite3.connect(self.path, isolation_level=None, timeout=60.0)
        except sqlite3.Error as exc:
            raise store_error(self.path, exc, "open the campaign store") from None
        try:
            self.conn.execute("PRAGMA journal_mode=WAL")
            self.conn.execute("PRAGMA synchronous=FULL")
            self.conn.executescript(_SCHEMA)
            self._check()
        except (sqlite3.Error, ValueError, TypeError, KeyError) as exc:
            if isinstance(exc, FinplanError):
                self.close()
                raise
            self.close()
            raise store_error(self.path, exc, "open the campaign store") from None

    def _check(self) -> None:
        """Refuse a damaged store before anything runs: SQLite's own check of its pages, then every row read."""
        problems = [row[0] for row in self.conn.execute("PRAGMA quick_check(5)").fetchall()]
        if problems != ["ok"]:
            raise StoreDamagedError(f"{self.path}: campaign store is damaged ({'; '.join(map(str, problems))[:200]}"
                                    f"); use another -o folder, or move {self.folder} away, to start the "
                                    f"campaign again")
        self.meta()
        self._read_runs("row >= 0")
        self.history()
        self.conn.execute("SELECT id, key, attempt, name, value, entered, user, entered_utc, how, corrects "
                          "FROM measurements").fetchall()

    def _rollback(self) -> None:
        conn = getattr(self, "conn", None)
        if conn is not None and conn.in_transaction:  # SQLite ends a transaction itself on an I/O error
            try:
                conn.execute("ROLLBACK")
            except sqlite3.Error:
                pass

    # --- opening ---------------------------------------------------------------------

    def _lock(self) -> Any:
        """Hold an exclusive lock on the folder: two campaigns writing one store would corrupt it."""
        from .folders import os_error

        path = self.folder / ".campaign.lock"
        try:
            fh = open(path, "a+")
        except OSError as exc:
            raise os_error(path, "cannot lock the campaign folder", exc) from None
        try:
            import fcntl

            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except ImportError:  # pragma: no cover - not POSIX: no lock
            pass
        except OSError:
            fh.close()
            raise InputError(f"{self.folder}: another campaign is running in this folder") from None
        return fh

    @_mapped("record the campaign in the store", decode=True)
    def _adopt(self, fp: str, restart: bool, meta: dict[str, str], source: str) -> None:
        old = self.meta().get("fingerprint")
        if old is not None and old != fp:
            if not restart:
                what = self.meta_value("source")
                self.close()
                raise StoreMismatchError(
                    f"{self.path}: holds a campaign of another recipe or design"
                    f"{f' ({what})' if what else ''} than {source or 'this one'}; "
                    f"use --restart to discard its runs, or another -o folder")
        created = self.meta_value("created") or time.strftime("%Y-%m-%dT%H:%M:%S")
        self.conn.execute("BEGIN IMMEDIATE")
        try:
            if old != fp:
                self.conn.execute("DELETE FROM runs")
                self.conn.execute("DELETE FROM meta")
            if old != fp or restart:
                self.conn.execute("DELETE FROM measurements")
                self.conn.execute("DELETE FROM run_history")
            if restart:
                self.conn.execute("DELETE FROM runs")
            items = dict(meta, fingerprint=fp, schema=_SCHEMA_VERSION, source=source, created=created)
            self.conn.executemany("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)",
                                  [(k, str(v)) for k, v in items.items()])
            self.conn.execute("COMMIT")
        except BaseException:
            self._rollback()
            raise

    @_mapped("read the campaign store", decode=True)
    def meta(self) -> dict[str, str]:
        return dict(self.conn.execute("SELECT key, value FROM meta").fetchall())

    @_mapped("read the campaign store", decode=True)
    def meta_value(self, key: str) -> str | None:
        row = self.conn.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return row[0] if row else None

    # --- runs --------------------------------------------------------------------------

    @_mapped("record the planned runs in the store")
    def add_runs(self, runs: Iterable[Any]) -> None:
        """Insert the planned runs (objects with key, seq, row, noise, replicate, seed, levels, overrides).

        Runs already present keep their status and results.
        """
        rows = [(r.key, r.seq, r.row, r.noise, r.replicate, r.seed, json.dumps(r.levels),
                 json.dumps(r.overrides, sort_keys=True, default=str)) for r in runs]
        self.conn.execute("BEGIN IMMEDIATE")
        self.conn.executemany(
            "INSERT OR IGNORE INTO runs (key, seq, row, noise, replicate, seed, levels, overrides) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, ?)", rows)
        self.conn.execute("COMMIT")

    @_mapped("record a run's start in the store")
    def mark_running(self, key: str) -> None:
        self.conn.execute("UPDATE runs SET status = 'running', attempts = attempts + 1, started = ? "
                          "WHERE key = ?", (time.time(), key))

    @_mapped("record a finished run in the store")
    def finish(self, key: str, status: str, summary: dict[str, Any] | None = None, error: str | None = None,
               wall_s: float | None = None) -> None:
        """Record a finished run; committed (durably) before this returns."""
        if status not in ("done", "failed", "timeout"):
            raise ValueError(f"unknown run status {status!r}")
        self.conn.execute(
            "UPDATE runs SET status = ?, summary = ?, error = ?, wall_s = ?, finished = ? WHERE key = ?",
            (status, None if summary is None else _json_safe(summary), error, wall_s, time.time(), key))

    @_mapped("read the campaign store", decode=True)
    def runs(self, *, confirmation: bool = False) -> list[StoredRun]:
        """The design's runs, in campaign order; with ``confirmation``, the confirmation runs (row 0) instead."""
        return self._read_runs("row = 0" if confirmation else "row > 0")

    def _read_runs(self, where: str) -> list[StoredRun]:
        cur = self.conn.execute(
            "SELECT key, seq, row, noise, replicate, seed, levels, overrides, status, summary, error, attempts, "
            f"wall_s FROM runs WHERE {where} ORDER BY seq")
        out = []
        for (key, seq, row, noise, rep, seed, levels, overrides, status, summary, error, attempts,
             wall_s) in cur.fetchall():
            out.append(StoredRun(key, seq, row, noise, rep, seed, json.loads(levels), json.loads(overrides),
                                 status, None if summary is None else json.loads(summary), error, attempts,
                                 wall_s))
        return out

    @_mapped("read the campaign store")
    def done_keys(self) -> set[str]:
        return {k for (k,) in self.conn.execute("SELECT key FROM runs WHERE status = 'done' AND row > 0")}

    @_mapped("read the campaign store")
    def counts(self) -> dict[str, int]:
        return dict(self.conn.execute("SELECT status, COUNT(*) FROM runs WHERE row > 0 GROUP BY status").fetchall())

    # --- measurements and re-runs ----------------------------------------------------------

    def run(self, key: str) -> StoredRun | None:
        for r in self.runs() + self.runs(confirmation=True):
            if r.key == key:
                return r
        return None

    @_mapped("record a re-run in the store")
    def rerun(self, key: str) -> None:
        """Set a run back to ``pending``; its finished record is kept in ``run_history`` (and its
        measurements, which belong to that attempt)."""
        from datetime import datetime, timezone

        self.conn.execute("BEGIN IMMEDIATE")
        try:
            self.conn.execute(
                "INSERT INTO run_history (key, attempt, status, summary, error, wall_s, started, finished, "
                "archived_utc) SELECT key, attempts, status, summary, error, wall_s, started, finished, ? "
                "FROM runs WHERE key = ? AND status != 'pending'",
                (datetime.now(timezone.utc).isoformat(timespec="seconds"), key))
            self.conn.execute("UPDATE runs SET status = 'pending', summary = NULL, error = NULL WHERE key = ?",
                              (key,))
            self.conn.execute("COMMIT")
        except BaseException:
            self._rollback()
            raise

    @_mapped("read the campaign store", decode=True)
    def history(self) -> list[dict[str, Any]]:
        cur = self.conn.execute("SELECT key, attempt, status, summary, error, wall_s, archived_utc FROM run_history "
                                "ORDER BY rowid")
        return [{"key": k, "attempt": a, "status": s, "summary": None if sm is None else json.loads(sm),
                 "error": e, "wall_s": w, "archived_utc": t} for k, a, s, sm, e, w, t in cur.fetchall()]

    @_mapped("record measurements in the store")
    def add_measurements(self, entries: list[tuple[str, dict[str, tuple[float, str]]]], *, user: str, how: str,
                         correct: bool = False, entered_utc: str | None = None) -> list[Measurement]:
        """Record measured values, ``[(run key, {name: (value, text as entered)}), ...]``, in one transaction.

        The run must exist and be done. A value already entered for the run's current attempt is refused
        (:class:`~finplan.errors.InputError`) unless ``correct``; a correction is a new entry that names the
        one it corrects, which is kept.  Nothing is written when any value is refused.
        """
        from datetime import datetime, timezone

        when = entered_utc or datetime.now(timezone.utc).isoformat(timespec="seconds")
        self.conn.execute("BEGIN IMMEDIATE")  # one writer at a time; others wait (busy timeout)
        try:
            out = []
            for key, values in entries:
                out += self._add(key, values, user, how, correct, when)
            self.conn.execute("COMMIT")
            return out
        except BaseException:
            self._rollback()
            raise

    def _add(self, key: str, values: dict[str, tuple[float, str]], user: str, how: str, correct: bool,
             when: str) -> list[Measurement]:
        row = self.conn.execute("SELECT status, attempts FROM runs WHERE key = ?", (key,)).fetchone()
        if row is None:
            raise InputError(f"{self.folder}: run {key} does not exist in this campaign "
                             f"(runs: {self._key_range()})")
        status, attempt = row
        if status != "done":
            raise InputError(f"{self.folder}: run {key} is {status}, not done: run it before "
                             f"recording its measurement")
        out = []
        for name, (value, text) in values.items():
            prev = self.conn.execute("SELECT id, value FROM measurements WHERE key = ? AND attempt = ? "
                                     "AND name = ? ORDER BY id DESC LIMIT 1", (key, attempt, name)).fetchone()
            if prev is not None and not correct:
                raise InputError(f"{self.folder}: run {key} already has {name}={prev[1]:g}; "
                                 f"add --correct to replace it (the first entry is kept)")
            if prev is None and correct:
                raise InputError(f"{self.folder}: run {key} has no {name} to correct; record it without "
                                 f"--correct")
            cur = self.conn.execute(
                "INSERT INTO measurements (key, attempt, name, value, entered, user, entered_utc, how, corrects) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (key, attempt, name, float(value), text, user, when, how, None if prev is None else prev[0]))
            out.append(Measurement(int(cur.lastrowid), key, attempt, name, float(value), text, user, when, how,
                                   None if prev is None else int(prev[0])))
        return out

    def _key_range(self) -> str:
        keys = [k for (k,) in self.conn.execute("SELECT key FROM runs WHERE row > 0 ORDER BY seq")]
        return f"{keys[0]} to {keys[-1]}" if keys else "none"

    @_mapped("read the campaign store", decode=True)
    def measurements(self, *, all_attempts: bool = True) -> list[Measurement]:
        """Every entry (originals and corrections), oldest first."""
        cur = self.conn.execute("SELECT id, key, attempt, name, value, entered, user, entered_utc, how, corrects "
                                "FROM measurements ORDER BY id")
        return [Measurement(*row) for row in cur.fetchall()]

    @_mapped("read the campaign store")
    def current_values(self) -> dict[str, dict[str, float]]:
        """run key -> response name -> the latest value entered for the run's current attempt."""
        cur = self.conn.execute(
            "SELECT m.key, m.name, m.value FROM measurements m JOIN runs r ON r.key = m.key "
            "AND r.attempts = m.attempt AND r.status = 'done' ORDER BY m.id")
        out: dict[str, dict[str, float]] = {}
        for key, name, value in cur.fetchall():
            out.setdefault(key, {})[name] = value
        return out

    def close(self) -> None:
        conn = getattr(self, "conn", None)
        if conn is not None:
            conn.close()
            self.conn = None  # type: ignore[assignment]
        fh = getattr(self, "_lock_fh", None)
        if fh is not None:
            fh.close()
            self._lock_fh = None

    def __enter__(self) -> "CampaignStore":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def read_store(folder: str | os.PathLike[str]) -> list[StoredRun]:
    """The runs of a campaign folder's store, read-only (safe while a campaign is running)."""
    path = Path(folder) / STORE_NAME
    if not path.exists():
        raise FileInputError(f"{path}: no campaign store here")
    try:
        conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=30.0)
    except sqlite3.Error as exc:
        raise store_error(path, exc, "open the campaign store") from None
    try:
        cur = conn.execute(
            "SELECT key, seq, row, noise, replicate, seed, levels, overrides, status, summary, error, attempts, "
            "wall_s FROM runs WHERE row > 0 ORDER BY seq")
        return [StoredRun(k, s, r, n, rep, seed, json.loads(lv), json.loads(ov), st,
                          None if sm is None else json.loads(sm), er, at, w)
                for (k, s, r, n, rep, seed, lv, ov, st, sm, er, at, w) in cur.fetchall()]
    except (sqlite3.Error, ValueError, TypeError) as exc:
        raise store_error(path, exc, "read the campaign store") from None
    finally:
        conn.close()


def open_store(folder: str | os.PathLike[str]) -> CampaignStore:
    """Open a campaign folder's existing store to record measurements or read its state.

    Takes no campaign lock: it may be used while ``taguchi run`` waits for a
    measurement; every write is one ``BEGIN IMMEDIATE`` transaction, so
    concurrent writers queue (busy timeout) and never corrupt the store.
    """
    return CampaignStore(folder, None)
