"""Option types and rendering helpers shared by the commands."""

from __future__ import annotations

from enum import Enum
from typing import Any, List

import typer


class Format(str, Enum):
    text = "text"
    json = "json"


SET_HELP = "Override a recipe key: dotted.key=value (value read as YAML); repeatable (default: none)."


def set_option() -> Any:
    return typer.Option([], "--set", "-s", help=SET_HELP, metavar="KEY=VALUE")


SetList = List[str]

LENIENT_HELP = ("A G-code program path (path.pattern: program): skip, with a warning, the words that cannot "
                "change the path (tool changes, coolant, pauses, G40/G49/G80/G54) instead of refusing them "
                "(sets path.lenient).")


def lenient_option() -> Any:
    return typer.Option(False, "--lenient", help=LENIENT_HELP)


def with_lenient(sets: List[str], lenient: bool) -> List[str]:
    """The ``--set`` items with ``path.lenient=true`` added when ``--lenient`` was given."""
    return list(sets) + (["path.lenient=true"] if lenient else [])

#: the ``-o`` value that means standard output
STDOUT = "-"


def is_stdout(path: Any) -> bool:
    """True when an output option was given as ``-`` (write to stdout)."""
    return path is not None and str(path) == STDOUT


def no_stdout(path: Any, what: str = "a folder") -> None:
    """Refuse ``-o -`` where the output is ``what`` (a run folder cannot go to stdout)."""
    if is_stdout(path):
        from ..errors import InputError

        raise InputError(f"--output -: this command writes {what}, which cannot go to stdout; give a path")


def check_outputs(*outputs: "tuple[str, Any]", inputs: Any = ()) -> None:
    """Check each ``(option, path)`` output file before any work (``-`` and None skipped): not a folder, a
    block device, a path under a file or a dangling link, and none of the command's ``inputs``
    (``(label, path)`` pairs, e.g. :func:`finplan.fileio.input_files` of the recipe).  OutputPathError, exit 2."""
    from ..errors import OutputPathError
    from ..fileio import check_output_path, same_file

    inputs = list(inputs)
    given = [(option, path) for option, path in outputs if path is not None and not is_stdout(path)]
    for i, (option, path) in enumerate(given):
        check_output_path(path, inputs, option)
        for other, earlier in given[:i]:
            if same_file(path, earlier):
                raise OutputPathError(f"{option} {path}: names the same file as {other}; give two files")


def echo_json(data: Any) -> None:
    """Print ``data`` as strict JSON (non-finite numbers as null; see :mod:`finplan.jsonio`)."""
    from ..jsonio import json_text

    typer.echo(json_text(data, indent=2))
