"""Where a campaign's runs execute: a local process pool or a Dask cluster.

Both run the same :func:`finplan.campaign.runner.execute_task`, so results do
not depend on the executor.  ``run(tasks, timeout_s, on_start)`` yields one
:class:`~finplan.campaign.runner.TaskOutcome` per task as runs finish.

The local pool is finplan's own small pool rather than
``concurrent.futures``: a run that hangs must be stopped alone (its worker
process is killed and replaced) without losing the other workers, and a
worker that dies (segfault, OOM kill) is reported as a failed run.  Its start
method is explicit: ``forkserver`` on Linux (fast, and safe with the threads
of the parent), ``spawn`` elsewhere; never a bare ``fork``.

The per-run timeout counts the run itself, not a worker's start-up: a local
worker imports what runs need (:func:`finplan.campaign.runner.prepare_worker`:
the planning and file modules, the backend's module and its optional
``warm_up()``) and then tells the campaign it has begun the run; the clock
starts then.  The forkserver preloads those modules once, so a fresh worker
(the first ones, or the replacement of a timed-out one) starts warm.  A worker
that has not begun its run within ``startup_timeout_s`` is stopped and the run
recorded as failed.

Dask: ``scheduler`` is an address (``tcp://host:8786``); without one a
``LocalCluster`` on 127.0.0.1 is started.  Every worker is warmed
(:func:`~finplan.campaign.runner.prepare_worker`) before the first task is
submitted, and at most one task per worker thread is in flight, so the timeout
counts from the start of a run.  Dask cannot kill a running task: a timed-out
run is recorded and abandoned, its worker thread runs on until the backend
returns.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import time
from collections import deque
from typing import TYPE_CHECKING, Any, Callable, Iterator, Sequence

from ..errors import InputError, unknown_name

if TYPE_CHECKING:  # pragma: no cover
    from .runner import RunTask, TaskOutcome

__all__ = ["make_executor", "LocalExecutor", "InlineExecutor", "DaskExecutor", "EXECUTORS", "default_start_method"]

EXECUTORS = ("local", "dask", "inline")


def default_start_method() -> str:
    return "forkserver" if sys.platform.startswith("linux") else "spawn"


def _outcome(key: str, status: str, error: str | None, wall_s: float) -> "TaskOutcome":
    from .runner import TaskOutcome

    return TaskOutcome(key, status, None, error, wall_s)


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # pragma: no cover - someone else's process: it exists
        return True
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):  # no /proc (macOS): os.kill said it exists
        return True


def _watch_parent(campaign_pid: int | None = None, period_s: float = 0.5) -> None:
    """Exit when the campaign that started this worker is gone (it was killed).

    Without it a worker of a campaign killed with SIGKILL would finish (or, with a
    hanging backend, never finish) its run as an orphan.  The campaign's own pid
    is watched: under ``forkserver`` the worker's parent is the fork server,
    which outlives the campaign as long as a worker holds its pipe.
    """
    import threading

    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(period_s)
            if os.getppid() != parent or (campaign_pid is not None and not _alive(campaign_pid)):
                # SIGTERM to itself first: a run that moves hardware stops the machine on it (feed hold and
                # reset, the robot program's stop) and ends the process; anything else dies at once
                from .single import STOP_WAIT_S

                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(STOP_WAIT_S + 5.0)
                os._exit(1)

    threading.Thread(target=watch, name="finplan-parent-watch", daemon=True).start()


def _worker_main(conn: Any, campaign_pid: int | None = None) -> None:
    """Loop of a pool worker: receive a task, warm up, say it has begun, send its outcome.

    Messages to the campaign: ``("started", key)`` once the task is unpickled and
    the worker is warm (the run's clock starts), then ``("outcome", TaskOutcome)``.
    Stops on None or a closed pipe.
    """
    import pickle

    from .runner import execute_task, prepare_worker

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops the workers
    _watch_parent(campaign_pid)
    while True:
        try:
            data = conn.recv_bytes()
        except (EOFError, OSError):
            return
        try:
            task = pickle.loads(data)
        except Exception as exc:  # noqa: BLE001 - a backend class that does not import here, ...
            # the key is unknown here: the campaign puts its own in (see _Worker.receive)
            message: tuple[str, Any] = ("outcome", _outcome("", "failed", f"the worker cannot read the task: "
                                                                          f"{type(exc).__name__}: {exc}", 0.0))
        else:
            if task is None:
                return
            if isinstance(task, _Warm):  # started ahead of its first run: get ready for it now, say nothing
                prepare_worker(task.backend)
                continue
            prepare_worker(task.backend)  # never raises: a backend that fails here fails in the run
            try:
                conn.send(("started", task.key))
            except (BrokenPipeError, OSError):
                return
            try:
                message = ("outcome", execute_task(task))
            except KeyboardInterrupt:  # SIGTERM in a run that moves hardware: the machine was stopped first
                return
        try:
            conn.send(message)
        except (BrokenPipeError, OSError):  # the campaign is gone (killed): nothing to report to
            return


class _Warm:
    """The message that tells a worker started ahead of its runs to import and warm up for ``backend``."""

    def __init__(self, backend: Any) -> None:
        self.backend = backend


class _Worker:
    def __init__(self, ctx: Any) -> None:
        self.conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=_worker_main, args=(child, os.getpid()), daemon=True,
                                name="finplan-campaign-worker")
        self.proc.start()
        child.close()
        self.task: "RunTask | None" = None
        self.sent = 0.0  # when the task was sent (perf_counter)
        self.started: float | None = None  # when the worker said it began the run (None: not yet)

    def warm(self, backend: Any) -> bool:
        """Have the worker import what runs on ``backend`` need and warm up now, before it is given a run
        (:func:`finplan.campaign.runner.prepare_worker`); False if the backend cannot be sent (the run
        warms it up as usual)."""
        import pickle

        try:
            data = pickle.dumps(_Warm(backend))
        except Exception:  # noqa: BLE001 - a backend that does not pickle fails in its run, as before
            return False
        self.conn.send_bytes(data)
        return True

    def give(self, task: "RunTask") -> None:
        import pickle

        self.task, self.sent, self.started = task, time.perf_counter(), None
        self.conn.send_bytes(pickle.dumps(task))

    def deadline(self, timeout_s: float | None, startup_timeout_s: float | None) -> float | None:
        """When this worker's task is overdue: the run's timeout once begun, the start-up allowance before."""
        if self.task is None:
            return None
        if self.started is None:
            return None if startup_timeout_s is None else self.sent + startup_timeout_s
        return None if timeout_s is None else self.started + timeout_s

    def receive(self) -> "TaskOutcome | None":
        """Read what the worker sent; the outcome when it is there.  Raises EOFError/OSError on a dead pipe."""
        while self.conn.poll():
            kind, value = self.conn.recv()
            if kind == "started":
                self.started = time.perf_counter()
            elif kind == "outcome":
                if not value.key and self.task is not None:
                    from dataclasses import replace

                    value = replace(value, key=self.task.key)
                return value
        return None

    def stop(self, kill: bool = False) -> None:
        if kill:
            # SIGTERM first: a run that moves hardware stops the machine on it (feed hold and reset, the robot
            # program's stop: finplan.campaign.single.run_recipe) and exits; anything else dies at once
            from .single import STOP_WAIT_S

            self.proc.terminate()
            self.proc.join(STOP_WAIT_S)
            if self.proc.is_alive():  # pragma: no cover - deaf to SIGTERM
                self.proc.kill()
        else:
            try:
                self.conn.send_bytes(_NONE)
            except OSError:
                self.proc.kill()
        self.proc.join(5.0)
        if self.proc.is_alive():  # pragma: no cover - a worker deaf to its pipe
            self.proc.kill()
            self.proc.join(5.0)
        self.conn.close()


_NONE = __import__("pickle").dumps(None)

#: how long a worker may take from receiving a task to beginning it (start-up, imports, warm-up) [s]
STARTUP_TIMEOUT_S = 600.0


class LocalExecutor:
    """A pool of ``jobs`` worker processes with per-run timeouts (counted from the start of each run)."""

    def __init__(self, jobs: int = 1, start_method: str | None = None,
                 startup_timeout_s: float | None = STARTUP_TIMEOUT_S) -> None:
        import multiprocessing as mp

        if jobs < 1:
            raise InputError(f"--jobs: must be >= 1, got {jobs}")
        self.jobs = jobs
        self.startup_timeout_s = startup_timeout_s
        self.start_method = start_method or default_start_method()
        try:
            self.ctx = mp.get_context(self.start_method)
        except ValueError:
            raise InputError(f"start method '{self.start_method}' is not available here; "
                             f"known: {', '.join(mp.get_all_start_methods())}") from None
        if self.start_method == "forkserver":
            # workers fork from a server that has imported the campaign code and what runs need once
            self.ctx.set_forkserver_preload(forkserver_preload())
        self.workers: list[_Worker] = []
        self._starting: Any = None  # the thread prestart() starts the workers on

    def __enter__(self) -> "LocalExecutor":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close(kill=exc[0] is not None)

    def prestart(self, backend: Any, count: int) -> None:
        """Start up to ``count`` workers now (at most ``jobs``) and have each get ready for runs on
        ``backend`` while the campaign still checks and plans its runs: their start-up and warm-up (about
        0.4-0.9 s: the fork server's imports, the backend's own) then overlap the checks instead of
        following them.  Returns at once: the workers are started on a helper thread (a fork server's
        first worker waits for the server's imports), which :meth:`run` and :meth:`close` wait for.  Nothing
        is sent to them until :meth:`run`; :meth:`close` stops them."""
        import threading

        self._settle()
        want = min(count, self.jobs)
        if self.start_method == "forkserver" and not self.workers:  # taken if the server is not running yet
            self.ctx.set_forkserver_preload(forkserver_preload(backend))

        def start() -> None:
            try:
                while len(self.workers) < want:
                    w = _Worker(self.ctx)
                    self.workers.append(w)
                    w.warm(backend)
            except Exception:  # noqa: BLE001 - run() starts what is missing and reports what fails
                pass

        self._starting = threading.Thread(target=start, name="finplan-pool-prestart", daemon=True)
        self._starting.start()

    def _settle(self) -> None:
        """Wait for the workers :meth:`prestart` is starting."""
        starting = getattr(self, "_starting", None)
        if starting is not None:
            starting.join()
            self._starting = None

    def close(self, kill: bool = False) -> None:
        self._settle()
        for w in self.workers:
            w.stop(kill=kill or w.task is not None)
        self.workers = []

    def run(self, tasks: Sequence["RunTask"], timeout_s: float | None = None,
            on_start: Callable[[str], None] | None = None) -> Iterator["TaskOutcome"]:
        from multiprocessing.connection import wait

        self._settle()
        queue = deque(tasks)
        n = min(self.jobs, len(queue))
        while len(self.workers) < n:
            self.workers.append(_Worker(self.ctx))
        busy = 0

        def feed(w: _Worker) -> None:
            nonlocal busy
            task = queue.popleft()
            if on_start:
                on_start(task.key)
            w.give(task)
            busy += 1

        for w in self.workers:
            if queue:
                feed(w)
        while busy:
            deadlines = [d for w in self.workers if (d := w.deadline(timeout_s, self.startup_timeout_s)) is not None]
            wait_s = max(0.0, min(deadlines) - time.perf_counter()) if deadlines else None
            ready = wait([w.conn for w in self.workers if w.task] + [w.proc.sentinel for w in self.workers if w.task],
                         timeout=wait_s)
            for i, w in enumerate(list(self.workers)):
                if w.task is None:
                    continue
                outcome = None
                replace = False
                if w.conn in ready or w.proc.sentinel in ready:
                    dead = False
                    try:
                        outcome = w.receive()
                    except (EOFError, OSError):
                        dead = True
                    if outcome is None and (dead or not w.proc.is_alive()):
                        code = w.proc.exitcode
                        if code is None:
                            w.proc.join(1.0)
                            code = w.proc.exitcode
                        outcome = _outcome(w.task.key, "failed", f"worker process died (exit code {code})",
                                           time.perf_counter() - (w.started or w.sent))
                        replace = True
                if outcome is None:
                    due = w.deadline(timeout_s, self.startup_timeout_s)
                    if due is not None and time.perf_counter() >= due:
                        if w.started is None:
                            outcome = _outcome(w.task.key, "failed",
                                               f"the worker did not begin the run within {self.startup_timeout_s:g} s "
                                               f"(start-up and imports; run stopped)", time.perf_counter() - w.sent)
                        else:
                            outcome = _outcome(w.task.key, "timeout", f"timed out after {timeout_s:g} s (run stopped)",
                                               time.perf_counter() - w.started)
                        replace = True
                if outcome is None:
                    continue
                w.task = None
                busy -= 1
                if replace:
                    w.stop(kill=True)
                    self.workers[i] = w = _Worker(self.ctx)
                # the caller commits the outcome before this generator goes on: a finished run is
                # stored before the next one starts
                yield outcome
                if queue:
                    feed(w)


class InlineExecutor:
    """Runs tasks one after the other in this process (no isolation, no timeout): for debugging and tests."""

    def __init__(self, jobs: int = 1, **_: Any) -> None:
        pass

    def __enter__(self) -> "InlineExecutor":
        return self

    def __exit__(self, *exc: Any) -> None:
        pass

    def run(self, tasks: Sequence["RunTask"], timeout_s: float | None = None,
            on_start: Callable[[str], None] | None = None) -> Iterator["TaskOutcome"]:
        from .runner import execute_task

        for task in tasks:
            if on_start:
                on_start(task.key)
            yield execute_task(task)


class DaskExecutor:
    """Runs tasks on a Dask cluster (``scheduler`` address) or on a LocalCluster on 127.0.0.1."""

    def __init__(self, jobs: int = 1, scheduler: str | None = None, processes: bool = True) -> None:
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise InputError("--executor dask needs dask.distributed: pip install 'finplan[dask]'") from None
        self.cluster = None
        try:
            if scheduler:
                self.client = Client(scheduler, timeout="10s")
            else:
                self.cluster = LocalCluster(n_workers=max(1, jobs), threads_per_worker=1, processes=processes,
                                            host="127.0.0.1", dashboard_address=None)
                self.client = Client(self.cluster)
        except (OSError, TimeoutError) as exc:
            self._shutdown()
            raise InputError(f"--scheduler {scheduler}: cannot reach the Dask scheduler ({exc})") from None
        self.slots = max(1, sum(self.client.nthreads().values()) or jobs)

    def _shutdown(self) -> None:
        for obj in (getattr(self, "client", None), self.cluster):
            if obj is not None:
                try:
                    obj.close()
                except Exception:  # noqa: BLE001 - closing is best effort
                    pass

    def __enter__(self) -> "DaskExecutor":
        return self

    def __exit__(self, *exc: Any) -> None:
        self._shutdown()

    def run(self, tasks: Sequence["RunTask"], timeout_s: float | None = None,
            on_start: Callable[[str], None] | None = None) -> Iterator["TaskOutcome"]:
        from .runner import execute_task

        from .runner import prepare_worker

        queue = deque(tasks)
        running: dict[Any, tuple[str, float]] = {}
        if tasks:
            # warm every worker first (imports, the backend's warm_up): the timeout then counts runs only
            self.client.run(prepare_worker, tasks[0].backend)

        def feed() -> None:
            while queue and len(running) < self.slots:
                task = queue.popleft()
                if on_start:
                    on_start(task.key)
                key = f"finplan-run-{task.key}-{os.urandom(4).hex()}"
                fut = self.client.submit(execute_task, task, pure=False, key=key)
                running[fut] = (task.key, time.perf_counter())

        feed()
        while running:
            wait_s = None
            if timeout_s is not None:
                wait_s = max(0.01, min(t0 + timeout_s for _, t0 in running.values()) - time.perf_counter())
            done, _ = _wait_quiet(list(running), wait_s)
            now = time.perf_counter()
            for fut in list(running):
                key, t0 = running[fut]
                if fut in done:
                    del running[fut]
                    try:
                        yield fut.result()
                    except Exception as exc:  # noqa: BLE001 - a worker lost, a deserialisation error...
                        yield _outcome(key, "failed", f"dask: {type(exc).__name__}: {exc}", now - t0)
                elif timeout_s is not None and now - t0 >= timeout_s:
                    del running[fut]
                    fut.cancel()
                    yield _outcome(key, "timeout", f"timed out after {timeout_s:g} s (abandoned on the Dask worker)",
                                   now - t0)
            feed()


def _wait_quiet(futures: list[Any], timeout_s: float | None) -> tuple[set[Any], set[Any]]:
    from distributed import wait

    try:
        done, pending = wait(futures, timeout=timeout_s, return_when="FIRST_COMPLETED")
        return set(done), set(pending)
    except TimeoutError:
        return set(), set(futures)


def forkserver_preload(backend: Any = None) -> list[str]:
    """The modules the local pool's fork server imports once, before it forks the first worker: the campaign
    code, :data:`~finplan.campaign.runner.WARM_MODULES`, and for ``backend`` (a name or a class) its own
    module and the modules it names in ``warm_modules`` (finplan's own only: a module of the user's is
    imported by each worker, as before)."""
    from .runner import WARM_MODULES

    mods = ["finplan.campaign.runner", *WARM_MODULES]
    if backend is not None:
        try:
            from .single import resolve_backend

            be = resolve_backend(backend)
            cls = be if isinstance(be, type) else type(be)
            mods += [cls.__module__, *getattr(be, "warm_modules", ())]
        except Exception:  # noqa: BLE001 - the campaign reports a backend it cannot resolve
            pass
    return [m for m in dict.fromkeys(mods) if m == "numpy" or m.startswith(("finplan.", "scipy.", "yaml"))]


#: the fork server's pid when :func:`start_server_early` started it (empty: it did not)
_EARLY_SERVER: list[int] = []


def start_server_early(backend: Any, *, executor: str = "local", start_method: str | None = None,
                       port: str | None = None) -> bool:
    """Start the local pool's fork server now, before the command has loaded its recipe: the server's imports
    (:func:`forkserver_preload`) then run on another CPU beside the command's own imports and checks, and the
    pool's workers fork from it that much sooner.  Returns whether it started one (:func:`stop_server_early`
    stops it).

    Only for the local executor with the fork server start method and a backend that moves no hardware
    (its capabilities with ``port``); nothing runs in the server until the campaign's checks have passed and
    the pool sends it work.  Never raises: a server not started here is started by the pool as before.
    """
    if executor != "local" or (start_method or default_start_method()) != "forkserver":
        return False
    try:
        from ..backends import effective_capabilities
        from ..backends.base import RunOptions
        from .single import resolve_backend

        be = resolve_backend(backend)
        if getattr(be, "capabilities", None) is None or \
                effective_capabilities(be, RunOptions(port=port)).moves_hardware:
            return False
        import multiprocessing as mp
        from multiprocessing import forkserver

        if forkserver._forkserver._forkserver_pid is not None:  # one runs already (or ran): the pool's
            return False
        mp.get_context("forkserver").set_forkserver_preload(forkserver_preload(backend))
        forkserver.ensure_running()
        pid = forkserver._forkserver._forkserver_pid
        if pid is None:  # pragma: no cover - ensure_running always starts one
            return False
        _EARLY_SERVER[:] = [pid]
        return True
    except Exception:  # noqa: BLE001 - the pool starts its server itself, and reports what fails
        return False


def stop_server_early() -> None:
    """Stop the fork server :func:`start_server_early` started, at once, whether or not it is still importing
    (a command that ends early, refused, must not leave it holding the command's standard output and error
    open until its imports end); the pool's workers are stopped before.  The next pool starts a new server.
    Never raises."""
    if not _EARLY_SERVER:
        return
    pid = _EARLY_SERVER.pop()
    try:
        from multiprocessing import forkserver

        server = forkserver._forkserver
        if server._forkserver_pid != pid:
            return
        os.kill(pid, signal.SIGKILL)
        server._stop()  # reaps it, closes its pipe and forgets its address
    except Exception:  # noqa: BLE001 - nothing is left to do for a server already gone
        pass


@contextlib.contextmanager
def server_started_early(backend: Any, *, executor: str = "local", port: str | None = None) -> Iterator[bool]:
    """:func:`start_server_early` for the block, :func:`stop_server_early` after it, however it ends."""
    started = start_server_early(backend, executor=executor, port=port)
    try:
        yield started
    finally:
        if started:
            stop_server_early()


def make_executor(name: str, jobs: int = 1, scheduler: str | None = None, start_method: str | None = None) -> Any:
    """The executor called ``name`` (local, dask, inline)."""
    if name == "local":
        if scheduler:
            raise InputError("--scheduler needs --executor dask")
        return LocalExecutor(jobs, start_method)
    if name == "dask":
        return DaskExecutor(jobs, scheduler)
    if name == "inline":
        return InlineExecutor(jobs)
    raise unknown_name("executor", name, list(EXECUTORS))
