"""Helper threads for compiled passes that release the GIL: one rule, one way to share the work.

Whether a helper thread may be used at all is :func:`finplan.sim.pages.helper_cpus`' rule (the
process's CPUs, 1 in a campaign's worker process or with ``FINPLAN_SIM_THREADS=1``).  Work that
may use one is cut into :data:`THREAD_PIECES` pieces that this thread and one helper take in turn
(:func:`on_threads`): a helper that gets no CPU on a busy machine leaves its share to the calling
thread instead of keeping it waiting.  The pieces must share no output; the results are the same
bits as one thread's.
"""

from __future__ import annotations

from typing import Any, Callable

#: pieces a range is cut into for two threads
THREAD_PIECES = 8


def helper_allowed() -> bool:
    """True where the process may use a helper thread (:func:`finplan.sim.pages.helper_cpus` >= 2)."""
    from .sim.pages import helper_cpus

    return helper_cpus() >= 2


def row_pieces(n: int, min_rows: int) -> list[tuple[int, int]]:
    """``[(0, n)]``, or range(n) in :data:`THREAD_PIECES` pieces ``(lo, hi)`` where there are at least
    ``min_rows`` rows and a helper thread is allowed."""
    if n >= min_rows and helper_allowed():
        cuts = [n * i // THREAD_PIECES for i in range(THREAD_PIECES + 1)]
        return [(cuts[i], cuts[i + 1]) for i in range(THREAD_PIECES)]
    return [(0, n)]


def on_threads(fn: Callable[[Any], Any], parts: list[Any]) -> list[Any]:
    """``fn(part)`` for each part, on this thread and one helper thread, each taking the next part not yet
    taken; the results in the parts' order (the first exception re-raised here, after both stopped)."""
    if len(parts) == 1:
        return [fn(parts[0])]
    import itertools
    import threading

    out: list[Any] = [None] * len(parts)
    err: list[BaseException] = []
    take = itertools.count()  # next() is atomic under the GIL

    def run() -> None:
        try:
            while not err:
                i = next(take)
                if i >= len(parts):
                    return
                out[i] = fn(parts[i])
        except BaseException as e:  # noqa: BLE001 - re-raised on the calling thread
            err.append(e)

    helper = threading.Thread(target=run, name="finplan-helper", daemon=True)
    helper.start()
    try:
        run()
    finally:
        helper.join()
    if err:
        raise err[0]
    return out


def beside(work: Callable[[], Any], gate: Callable[[], Any]) -> None:
    """``work()`` on a second thread while ``gate()`` runs on this one (its warnings are this thread's);
    both end before this returns.  The gate's error comes first (the caller then discards the work's
    output), then the work's."""
    import threading

    failed: list[BaseException] = []

    def run() -> None:
        try:
            work()
        except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
            failed.append(exc)

    t = threading.Thread(target=run, name="finplan-write", daemon=True)
    t.start()
    try:
        gate()
    finally:
        t.join()
    if failed:
        raise failed[0]
