"""One exception tree for finplan.

Every class subclasses :class:`FinplanError` and the fitting builtin, and
carries the CLI exit code it maps to: 2 for bad usage or input, 1 for a
failure of the work.  The CLI maps them in one place (``finplan.cli.main``);
anything else that escapes is a bug and keeps its traceback.

Messages follow ``<what>, <where>, <why>``: name the quantity, the value, the
limit and the place, e.g. ``recipes/die.yaml: path.stepover_mm: must be > 0,
got -0.2``.
"""

from __future__ import annotations


class FinplanError(Exception):
    """Base of every error finplan raises on purpose."""

    exit_code = 1


# --- bad usage or bad input: exit 2 -------------------------------------------------


class InputError(FinplanError, ValueError):
    """Bad input: unreadable file, invalid value, wrong option."""

    exit_code = 2


class FileInputError(InputError, OSError):
    """A file that is missing, unreadable or of an unknown format."""


class RecipeError(InputError):
    """A recipe (or a ``--set`` override) that does not validate."""


class SurfaceError(InputError):
    """A surface file or spec that is malformed (knots, weights, net, NaN...)."""


class ProjectionError(InputError):
    """A point whose ray misses the mesh, or a region outside the surface."""


class PathError(InputError):
    """Path parameters that cannot give a path (order, stepover, taught points...)."""


class LimitError(InputError):
    """A plan that exceeds a machine or actuator limit; nothing is sent."""


class OutputPathError(InputError, OSError):
    """An output path that cannot be written as asked: a folder, a block device or socket, a path under a
    file, a folder without write permission, a symbolic link to a missing file, or one of the command's own
    input files.  Nothing is written."""


class DesignError(InputError):
    """A factor set that does not fit an orthogonal array, bad factor file."""


class DataError(InputError):
    """A results table that cannot be analysed (non-numeric, missing, duplicate...)."""


class UnknownNameError(InputError, KeyError):
    """An unknown registry name (pattern, controller, backend...); lists the known ones."""

    def __str__(self) -> str:  # KeyError quotes its message otherwise
        return str(self.args[0]) if self.args else ""


# --- failure of the work: exit 1 ----------------------------------------------------


class WorkError(FinplanError, RuntimeError):
    """The input was valid but the work failed."""

    exit_code = 1


class WriteError(WorkError, OSError):
    """Writing an output failed part-way (disk full, file too large, I/O error, a closed stdout); no
    half-written file is left (what already went to a device or stdout excepted)."""


class InfeasiblePlanError(WorkError):
    """A valid request with no feasible plan."""


class BackendError(WorkError):
    """A backend failed, timed out, or reported an error."""


class SimulationDivergedError(WorkError):
    """The simulated loop went unstable; the message says when and which signal."""


class IdentificationError(WorkError):
    """Measured data that cannot determine a model (too short, not excited, saturated, non-finite), or a
    model that does not validate; nothing is written."""


# --- warnings: the work goes on, the CLI prints ``Warning: ...`` on stderr --------------


class FinplanWarning(UserWarning):
    """Base of the warnings finplan issues (``warnings.warn``); the CLI prints them as ``Warning: <message>``."""


def unknown_name(kind: str, name: object, known: "list[str] | tuple[str, ...]") -> UnknownNameError:
    """Build the standard error for an unknown registry name, with a suggestion."""
    import difflib

    known = sorted(known)
    close = difflib.get_close_matches(str(name), known, n=1)
    hint = f" (did you mean '{close[0]}'?)" if close else ""
    return UnknownNameError(f"unknown {kind} '{name}'{hint}; known: {', '.join(known)}")


# --- interruptions: the run was stopped from outside (not an error of finplan) -----------------------------


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a run that moves hardware, raised once the machine was stopped (feed hold, program stop).

    A ``KeyboardInterrupt`` (so no ``except Exception`` takes it for a failed run); the message says
    what was done.  The CLI prints it as one ``Error:`` line and exits with ``exit_code``.
    """

    exit_code = 130

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "interrupted"


class Terminated(Interrupted):
    """SIGTERM (``timeout(1)``, systemd, ``docker stop``) during a run that moves hardware: as Ctrl-C, exit 143."""

    exit_code = 143

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "terminated (SIGTERM)"
