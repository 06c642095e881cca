"""The typer application and its command groups (commands register on these).

Only typer is imported here: heavy libraries are imported inside command
bodies so ``finplan --help`` and ``--version`` start fast.
"""

from __future__ import annotations

import contextlib
import errno
import io
import os
import re
import sys
from typing import Any, Iterator

import typer
import typer.core

from ..errors import FinplanError

try:  # typer >= 0.22 vendors click as typer._click; older ones use click itself
    from typer._click.exceptions import ClickException, UsageError
except ImportError:  # pragma: no cover
    from click.exceptions import ClickException, UsageError

#: help option names of every command
HELP_NAMES = ["-h", "--help"]


class FinplanGroup(typer.core.TyperGroup):
    """Root group: maps every error to an exit code and one line, in one place.

    * A :class:`~finplan.errors.FinplanError` prints ``Error: ...`` on stderr
      and exits with its ``exit_code`` (2 bad input, 1 failure of the work).
    * A usage error of the parser (unknown option, bad choice, missing
      argument) prints ``Error: <command>: <message>; try '<command> --help'``
      on one line and exits 2, not typer's boxed panel.
    * A closed pipe on stdout (``finplan ... -o - | head``) ends quietly with exit 0.
    * An ``OSError`` that names a file, or a failed write on stdout (``> /dev/full``),
      is the last resort for OS errors the library did not map itself:
      ``Error: <file>: <strerror>`` (exit 2 for a path that cannot be used, 1 for a
      failed write).  A command started with stdout closed (``>&-``) is refused
      (exit 2) before it runs: what it prints would be lost, and the next file it
      opened would take descriptor 1.
    * Anything else keeps its traceback: it is a bug.

    It also gives every command's help one placeholder style
    (:func:`apply_help_style`).
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        apply_help_style(self)

    #: True while :meth:`main` runs standalone: a command's return value is then not an exit code
    _standalone = False

    def invoke(self, ctx):  # type: ignore[override]
        try:
            with _finplan_warnings_on_stderr():
                rv = super().invoke(ctx)
            return None if self._standalone else rv
        except FinplanError as exc:
            message = " ".join(str(exc).split("\n")).strip() or type(exc).__name__
            typer.echo(f"Error: {message}", err=True)
            raise typer.Exit(exc.exit_code) from None
        except KeyboardInterrupt as exc:  # finplan.errors.Interrupted / Terminated say what was stopped
            typer.echo(f"Error: {' '.join(str(exc).split()) or 'interrupted'}", err=True)
            raise typer.Exit(getattr(exc, "exit_code", 130)) from None
        except OSError as exc:
            if exc.errno == errno.EPIPE and exc.filename in (None, STDOUT_NAME):
                # the reader of stdout went away (| head): what was asked for was delivered up to there
                _detach_stdout()
                raise typer.Exit(0) from None
            mapped = os_error_line(exc)
            if mapped is None:
                raise
            line, code = mapped
            typer.echo(f"Error: {line}", err=True)
            if exc.filename == STDOUT_NAME:
                _detach_stdout()  # what is still buffered for it cannot be written either
            raise typer.Exit(code) from None

    def main(self, args: Any = None, prog_name: Any = None, complete_var: Any = None,  # type: ignore[override]
             standalone_mode: bool = True, **extra: Any) -> Any:
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        if sys.stdout is None:  # started with descriptor 1 closed (>&-)
            typer.echo("Error: standard output is closed; redirect it (> /dev/null) to discard what the "
                       "command prints", err=True)
            sys.exit(2)
        _name_stdout()
        self._standalone = True
        try:
            code = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except UsageError as exc:
            if type(exc).__name__ == "NoArgsIsHelpError":  # a bare group: its help was shown
                text = exc.format_message()
                if text.strip():
                    typer.echo(text, err=True)
            else:
                typer.echo(usage_error_line(exc), err=True)
            code = exc.exit_code
        except ClickException as exc:  # not a usage error (e.g. a file click could not open)
            typer.echo(f"Error: {' '.join(exc.format_message().split())}", err=True)
            code = exc.exit_code
        except typer.Abort:
            typer.echo("Error: aborted", err=True)
            code = 1
        except OSError as exc:  # while parsing, before a command ran: --help or --version on a bad stdout
            mapped = None if exc.errno == errno.EPIPE else os_error_line(exc)
            if exc.errno != errno.EPIPE and mapped is None:
                raise
            if mapped is not None:
                typer.echo(f"Error: {mapped[0]}", err=True)
            code = 0 if mapped is None else mapped[1]
            if exc.errno == errno.EPIPE or exc.filename == STDOUT_NAME:
                _detach_stdout()
        finally:
            self._standalone = False
        if not isinstance(code, int) or isinstance(code, bool):  # None: the command finished
            code = 0
        try:
            sys.stdout.flush()
        except OSError as exc:  # a closed pipe (or a full disk) found at the last flush
            if exc.errno == errno.EPIPE:
                code = 0
            else:
                mapped = os_error_line(exc)
                if mapped is None:
                    raise
                typer.echo(f"Error: {mapped[0]}", err=True)
                code = code or mapped[1]
            _detach_stdout()
        except ValueError:  # stdout already closed
            pass
        sys.exit(code)


@contextlib.contextmanager
def _finplan_warnings_on_stderr():
    """finplan's warnings (:class:`~finplan.errors.FinplanWarning`) as ``Warning: <message>`` lines on stderr."""
    import warnings

    from ..errors import FinplanWarning

    with warnings.catch_warnings():
        warnings.simplefilter("default", FinplanWarning)  # each message once
        shown = warnings.showwarning

        def show(message, category, filename, lineno, file=None, line=None):  # type: ignore[no-untyped-def]
            if issubclass(category, FinplanWarning):
                typer.echo("Warning: " + " ".join(str(message).split()), err=True)
            else:
                shown(message, category, filename, lineno, file, line)

        warnings.showwarning = show
        yield


def usage_error_line(exc: "UsageError") -> str:
    """``Error: <command path>: <message>; try '<command path> --help'``: one line."""
    message = " ".join(exc.format_message().split())
    message = message.replace("Value error, ", "")  # typer's coercion prefix says nothing
    message = re.sub(r"\.? Did you mean (.+?)\?", r" (did you mean \1?)", message)  # finplan's own phrasing
    message = message.replace("(Possible options:", "(possible options:")
    message = message[:1].lower() + message[1:] if message[:1].isupper() and message[1:2].islower() else message
    ctx = getattr(exc, "ctx", None)
    if ctx is None:
        return f"Error: {message}"
    path = ctx.command_path
    return f"Error: {path}: {message.rstrip('.')}; try '{path} --help'"


#: the ``filename`` of an OSError from a write on stdout (see :func:`_name_stdout`)
STDOUT_NAME = "<stdout>"


class _NamedStdoutRaw(io.FileIO):
    """Descriptor 1 whose write errors carry ``filename='<stdout>'``, so a failed write on stdout is told
    from any other OSError without a filename (which stays a bug with its traceback)."""

    def write(self, b):  # type: ignore[no-untyped-def, override]
        try:
            return super().write(b)
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, STDOUT_NAME) from None


def _name_stdout() -> None:
    """Put :class:`_NamedStdoutRaw` under ``sys.stdout`` when it is the process's descriptor 1 (the console
    script; not a test runner's buffer)."""
    out = sys.stdout
    if not isinstance(out, io.TextIOWrapper) or isinstance(getattr(out.buffer, "raw", None), _NamedStdoutRaw):
        return
    try:
        if out.fileno() != 1:
            return
        out.flush()
    except (OSError, ValueError):
        return
    sys.stdout = io.TextIOWrapper(io.BufferedWriter(_NamedStdoutRaw(1, "w", closefd=False)),
                                  encoding=out.encoding, errors=out.errors,
                                  line_buffering=out.line_buffering, write_through=out.write_through)


def os_error_line(exc: OSError) -> "tuple[str, int] | None":
    """``(<file>: <what failed> (<strerror>), exit code)`` for an OSError on a named file or on stdout; None
    for any other OSError (a bug: it keeps its traceback)."""
    if exc.filename is None:
        return None
    from ..fileio import output_error

    if exc.filename == STDOUT_NAME:
        return str(output_error("standard output", "cannot write", exc)), 1
    name = f"{exc.filename} -> {exc.filename2}" if exc.filename2 is not None else str(exc.filename)
    err = output_error(name, type(exc).__name__, exc)
    return f"{name}: {exc.strerror or type(exc).__name__}", err.exit_code


def _detach_stdout() -> None:
    """Point file descriptor 1 at /dev/null so the interpreter's last flush cannot fail again."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # not a real file (a test runner's buffer)
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
    finally:
        os.close(devnull)


def iter_commands(group: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any]]:
    """Every command under ``group`` (a click group) with its name path, groups included, depth first."""
    for name, cmd in getattr(group, "commands", {}).items():
        yield path + (name,), cmd
        yield from iter_commands(cmd, path + (name,))


def _choices(param: Any) -> list[str] | None:
    desc = getattr(param, "type_descriptor", None)
    if desc is not None and getattr(desc, "is_choice", False) and desc.choices:
        return [str(getattr(c, "value", c)) for c in desc.choices]
    choices = getattr(getattr(param, "type", None), "choices", None)
    return [str(getattr(c, "value", c)) for c in choices] if choices else None


def _no_type(ctx: Any = None) -> None:
    return None


#: per click parameter type, its subclass whose placeholder is empty (:func:`_untyped`)
_UNTYPED: dict[type, type] = {}


def _untyped(param_type: Any) -> Any:
    """A copy of ``param_type`` (it still converts the value) whose help placeholder is empty: the
    argument's own name is its placeholder, with no ``<path>`` beside it (typer 0.28's help asks the
    type; 0.29's asks ``display_type_rich``)."""
    import copy

    cls = type(param_type)
    quiet = _UNTYPED.get(cls)
    if quiet is None:
        quiet = _UNTYPED[cls] = type(cls.__name__, (cls,), {"get_metavar": lambda self, *a, **k: ""})
    out = copy.copy(param_type)
    out.__class__ = quiet
    return out


def apply_help_style(group: Any) -> None:
    """One placeholder style in every ``--help``.

    A value is named in upper case (``FILE``, ``DIR``, ``KEY=VALUE``, ``N``,
    ``SECONDS``: set by each option's ``metavar``); a choice lists its values
    (``text|json``); a flag shows no placeholder; an argument without a
    metavar is named by its parameter in upper case, with no type beside it.
    """
    from typer.models import Context

    for _, cmd in [((), group), *iter_commands(group)]:
        for param in cmd.params:
            if getattr(param, "is_flag", False):
                param.metavar = ""
            elif param.metavar is None:
                choices = _choices(param)
                if choices:
                    param.metavar = "|".join(choices)
                elif getattr(param, "param_type_name", "") == "argument" and param.name:
                    param.metavar = param.name.upper()
            if getattr(param, "param_type_name", "") == "argument":
                param.display_type_rich = _no_type  # the placeholder names it; no "<path>" beside it
                if not hasattr(type(param), "display_type_rich") and getattr(param, "type", None) is not None:
                    param.type = _untyped(param.type)
        help_opt = cmd.get_help_option(Context(cmd, help_option_names=HELP_NAMES))
        if help_opt is not None:
            help_opt.metavar = ""


def _version(value: bool) -> None:
    if value:
        from .. import __version__

        typer.echo(f"finplan {__version__}")
        raise typer.Exit()


root = typer.Typer(
    cls=FinplanGroup,
    name="finplan",
    help="Process planning and experiment design for robotic grinding and polishing.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    context_settings={"help_option_names": HELP_NAMES},
)


@root.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version and exit.")) -> None:
    """Process planning and experiment design for robotic grinding and polishing."""


def _group(name: str, help_text: str) -> typer.Typer:
    g = typer.Typer(name=name, help=help_text, no_args_is_help=True)
    root.add_typer(g, name=name)
    return g


recipe_app = _group("recipe", "Validate recipes and print their schema.")
surface_app = _group("surface", "Inspect workpiece surfaces (NURBS, B-spline, meshes).")
path_app = _group("path", "Plan tool paths and measure their quality.")
taguchi_app = _group("taguchi", "Design, run and analyse Taguchi experiments.")
backends_app = _group("backends", "List the installed run backends.")
ident_app = _group("ident", "Identify the actuator from measurements: excitation signals, transfer-function fits.")
tune_app = _group("tune", "Gains by pole placement: PIDFF torque loop, Luenberger observer, PD-ADRC joint.")
calibrate_app = _group("calibrate", "Fit the cell to measurements: payload and sensor offsets, Preston coefficient, contact stiffness.")


def stdout_is_terminal() -> bool:
    return sys.stdout.isatty()
