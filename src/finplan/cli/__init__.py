"""finplan's command line: a thin layer over the library.

Each command module registers its commands on the groups of
:mod:`finplan.cli._apps`.  ``from finplan.cli import app`` imports them all;
the console script (:func:`main`) imports only the modules of the command
it was given (``finplan path generate`` loads ``cli/path.py`` and
``cli/reach.py``, ``finplan --version`` none), since importing and building
all of them is a third of a command's start-up.  ``--help``, a bare
``finplan`` and an unknown command load them all.
"""

from __future__ import annotations

import importlib
import sys
from typing import Any, Sequence

# command modules, imported for their registrations (each imports only typer at the top)
_COMMANDS = ("recipe", "surface", "path", "reach", "taguchi", "campaign", "run", "backends", "ident", "tune", "calibrate")

#: the command modules that register on each first word of a command line (a group, or the ``run``
#: command), in the order of :data:`_COMMANDS`; tests/test_perf_path.py checks it against the registrations
MODULES_OF: dict[str, tuple[str, ...]] = {
    "recipe": ("recipe",), "surface": ("surface",), "path": ("path", "reach"), "taguchi": ("taguchi", "campaign"),
    "run": ("run",), "backends": ("backends",), "ident": ("ident",), "tune": ("tune",), "calibrate": ("calibrate",),
}


def load_commands(names: Sequence[str] = _COMMANDS) -> None:
    """Import the command modules ``names`` (a module already imported is not imported again)."""
    for name in names:
        try:
            importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as exc:  # a command module not written yet
            if exc.name != f"{__name__}.{name}":
                raise


def modules_for(args: Sequence[str]) -> tuple[str, ...]:
    """The command modules a command line (without the program name) needs; all of them when unsure."""
    from ._apps import HELP_NAMES

    words = [a for a in args if not a.startswith("-")]
    if words:
        return MODULES_OF.get(words[0], _COMMANDS)
    if "--version" in args and not any(a in HELP_NAMES for a in args):
        return ()
    return _COMMANDS


def __getattr__(name: str) -> Any:
    if name == "app":
        from ._apps import root

        load_commands()
        return root
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def main() -> None:
    """Console-script entry point.

    When the command has ended, every object still alive is frozen out of the garbage
    collector (:func:`gc.freeze`): the process exits next, and the interpreter's shutdown then
    neither traverses nor tears down the command's cyclic structures one by one (modules,
    classes, typer's and pydantic's tables), 35-55 ms of every command on this machine.
    Everything that must happen at exit still does: files are written and closed by the
    commands themselves, ``atexit`` handlers run, and objects freed by reference counting
    are freed as before.

    It also sets ``OPENBLAS_NUM_THREADS=1`` unless the user set it (before numpy is imported).
    """
    if "numpy" not in sys.modules:
        # one BLAS thread (a user's own setting wins): finplan's matrices are small, and OpenBLAS's idle
        # threads spin on the CPU a command's own helper threads need (16 % of a `finplan run`'s CPU)
        import os

        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from ._apps import root

    load_commands(modules_for(sys.argv[1:]))
    try:
        root()
    finally:
        import gc

        gc.freeze()


__all__ = ["app", "main"]
