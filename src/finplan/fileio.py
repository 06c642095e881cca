"""Atomic output: a failed command leaves no half-written file behind."""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from pathlib import Path
from typing import IO, Iterator

from .errors import FileInputError


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str], mode: str = "w", *, encoding: str | None = "utf-8",
                 newline: str | None = None) -> Iterator[IO]:
    """Write to a temporary file beside ``path`` and rename it over ``path`` on success.

    If the body raises, the temporary file is removed and ``path`` is untouched
    (an existing file there is not lost).
    """
    path = Path(path)
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    binary = "b" in mode
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent or ".")
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the usual mode
        with os.fdopen(fd, mode, **({} if binary else {"encoding": encoding, "newline": newline})) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_write(path, "w") as fh:
        fh.write(text)


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_write(path, "wb") as fh:
        fh.write(data)


#: most bytes :func:`read_text` reads by default (programs, trajectory CSVs, tables)
MAX_READ_BYTES = 512 * 2**20
#: most bytes of a recipe, surface spec, geomdl JSON or factor file
MAX_SPEC_BYTES = 64 * 2**20

_NOT_REGULAR = ((stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                (stat.S_ISSOCK, "a socket"))


def read_text(path: str | os.PathLike[str], what: str = "file", *, max_bytes: int = MAX_READ_BYTES) -> str:
    """Read a text file, turning OS errors into one clear :class:`FileInputError`.

    Only a regular file (or a pipe, as ``<(cmd)`` gives) is read, and at most
    ``max_bytes`` of it: a device (``/dev/zero``, or a symlink to it) or a
    larger file is refused before it is read.  Newlines are read as
    :meth:`pathlib.Path.read_text` reads them (``\\r\\n`` and ``\\r`` become ``\\n``).
    """
    p = Path(path)
    cap = f"{max_bytes / 2**20:g} MB"
    try:
        st = os.stat(p)  # follows symlinks: what would be read
        _check_readable_kind(p, st.st_mode, what)
        if stat.S_ISREG(st.st_mode) and st.st_size > max_bytes:
            raise FileInputError(f"{p}: {what} is larger than {cap} ({st.st_size:,} bytes); "
                                 f"finplan reads at most {cap} of it")
        with open(p, "rb") as fh:
            _check_readable_kind(p, os.fstat(fh.fileno()).st_mode, what)  # the file opened, not a swapped one
            data = fh.read(max_bytes + 1)
        if len(data) > max_bytes:
            raise FileInputError(f"{p}: {what} is larger than {cap}; finplan reads at most {cap} of it")
        text = data.decode("utf-8")
        return text.replace("\r\n", "\n").replace("\r", "\n") if "\r" in text else text
    except FileInputError:
        raise
    except FileNotFoundError:
        raise FileInputError(f"{p}: {what} not found") from None
    except IsADirectoryError:
        raise FileInputError(f"{p}: is a directory, expected a {what}") from None
    except PermissionError:
        raise FileInputError(f"{p}: {what} not readable (permission denied)") from None
    except UnicodeDecodeError as exc:
        raise FileInputError(f"{p}: {what} is not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise FileInputError(f"{p}: cannot read {what} ({exc.strerror})") from None


def _check_readable_kind(p: Path, mode: int, what: str) -> None:
    if stat.S_ISDIR(mode):
        raise IsADirectoryError
    for test, kind in _NOT_REGULAR:
        if test(mode):
            raise FileInputError(f"{p}: is {kind}, not a regular file; expected a {what}")
