"""The backend protocol: ``backend.run(plan, options) -> RunResult``.

Backends are found through the entry-point group ``finplan.backends`` (the
built-ins are registered there too, in ``pyproject.toml``).  Planning is pure;
only backends act.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Protocol, runtime_checkable

if TYPE_CHECKING:  # pragma: no cover
    from ..planning import Plan


@dataclass(frozen=True)
class Capabilities:
    """What a backend can do."""

    simulate: bool = False
    write_program: bool = False
    stream: bool = False
    #: True if running it moves real hardware: then ``--execute`` is required
    moves_hardware: bool = False

    def names(self) -> list[str]:
        return [n for n in ("simulate", "write_program", "stream", "moves_hardware") if getattr(self, n)]


class StopRequest(threading.Event):
    """Set when a run must stop now: its timeout passed, SIGTERM or Ctrl-C came (``reason`` says which).

    A backend that moves hardware watches ``options.stop`` while it runs (at
    least every half second): once it is set, it stops the machine (feed hold
    and reset, the robot program's stop), logs that, and raises
    :class:`~finplan.errors.BackendError`.  The caller
    (:func:`finplan.campaign.single.run_recipe`) waits a bounded time for it.
    """

    reason: str = ""

    def request(self, reason: str) -> None:
        """Ask the run to stop, saying why (``"timed out after 3 s"``, ``"SIGTERM"``)."""
        if not self.is_set():
            self.reason = reason
        self.set()


@dataclass(frozen=True)
class RunOptions:
    """How to run.

    out_dir : folder for the run's files (None: write nothing).
    execute : allow a backend that moves hardware to act.
    port : serial device or ``tcp://host:port`` for streaming backends.
    timeout_s : give up after this long (None: no limit).
    extra : backend-specific options.
    progress : optional callback ``progress(fraction, message)``.
    stop : a :class:`StopRequest` the caller sets to stop the run (timeout, SIGTERM, Ctrl-C); None: no
        one will (the backend may run in the main thread and see ``KeyboardInterrupt`` instead).
    """

    out_dir: Path | None = None
    execute: bool = False
    port: str | None = None
    timeout_s: float | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)
    progress: Callable[[float, str], None] | None = None
    stop: StopRequest | None = None


@dataclass
class RunResult:
    """What a run gives back.

    summary : the SPEC.md ``summary.json`` keys (floats; NaN where not applicable).
    trace : column name -> (n,) array (``t_s`` first), written as ``trace.csv``.
    files : name -> path of files the backend wrote.
    log : lines of the backend's log.
    backend : name of the backend that ran.
    """

    summary: dict[str, float]
    trace: dict[str, Any] = field(default_factory=dict)
    files: dict[str, Path] = field(default_factory=dict)
    log: list[str] = field(default_factory=list)
    backend: str = ""

    def trace_frame(self):
        import pandas as pd

        return pd.DataFrame(self.trace)


@runtime_checkable
class Backend(Protocol):
    """A run backend (see ``docs/backends.md``).

    Optional methods finplan uses when present:

    * ``capabilities_for(options) -> Capabilities``: what the backend does
      with these options (the ``gcode`` backend moves hardware only with a
      port); the safety gate asks it before ``run``.
    * ``preview(plan, options) -> str``: what ``finplan run --dry-run``
      prints (the program that would be sent).
    * ``comment(text) -> str``: ``text`` as one comment line of that program;
      with it, the dry run's notes go inside the program as comments, so its
      output is itself a valid program.
    * ``check_recipe(recipe) -> None``: refuse, before planning, a recipe
      this backend cannot run (InputError family); ``finplan run`` and every
      run of ``taguchi run`` (all before the first one starts) call it.
    * ``check_plan(plan) -> None``: refuse a plan this backend cannot run
      (the sim backend: too many simulated steps); ``taguchi run`` calls it
      for every distinct variant's plan before the first run starts.
    * ``summary_keys``: the keys of every summary it returns; ``taguchi run``
      refuses an ``experiment.response`` not among them before the first run.
    * ``warm_up() -> None``: import what runs need; a campaign worker calls it
      before its first run's timeout clock starts.

    A backend that moves hardware watches ``options.stop`` (a
    :class:`StopRequest`) while it runs: set on the run's timeout, SIGTERM or
    Ctrl-C, it stops the machine, logs it and raises.
    """

    name: str
    version: str
    capabilities: Capabilities

    def run(self, plan: "Plan", options: RunOptions) -> RunResult: ...
