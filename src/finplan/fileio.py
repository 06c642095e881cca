"""Atomic output: a failed command leaves no half-written file behind.

An output path is looked at before anything is written (:func:`output_target`): a regular file is
replaced atomically, a character device, FIFO or open descriptor (``/dev/null``, ``/dev/stdout``) is
written directly and never replaced, a symbolic link to a file writes that file; a folder, a block
device, a socket, a dangling link or a path under a file is refused.  OS errors become one line
``<path>: <what failed> (<strerror>)`` (:class:`~finplan.errors.OutputPathError`, exit 2, or
:class:`~finplan.errors.WriteError`, exit 1).  :func:`check_output_path` and :func:`check_output_dir`
check an output before the work, with :func:`refuse_input` against the command's own inputs
(:func:`input_files` of a recipe).
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import stat
import sys
import tempfile
from pathlib import Path
from typing import IO, Any, Callable, Iterable, Iterator

from .errors import FileInputError, FinplanError, OutputPathError, WriteError


#: errno values that mean "this output path cannot be used" (exit 2), not "the write failed" (exit 1)
_PATH_ERRNOS = frozenset({errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOENT, errno.ENOTDIR, errno.EISDIR,
                          errno.EEXIST, errno.ENAMETOOLONG, errno.ELOOP, errno.ENXIO})


def output_error(path: str | os.PathLike[str], what: str, exc: OSError) -> FinplanError:
    """``<path>: <what failed> (<strerror>)`` as the fitting error: :class:`OutputPathError` (exit 2) when
    the path cannot be used (permission, read-only, not a folder...), :class:`WriteError` (exit 1) when the
    write itself failed (disk full, file too large, I/O error)."""
    reason = exc.strerror or type(exc).__name__
    cls = OutputPathError if exc.errno in _PATH_ERRNOS else WriteError
    return cls(f"{path}: {what} ({reason})")  # OSError's fields stay unset: they would change str()


def _ours(exc: BaseException, *names: object) -> bool:
    """True for an OSError about one of ``names`` (or about no file: a write on an open handle)."""
    if not isinstance(exc, OSError) or isinstance(exc, FinplanError):
        return False
    return exc.filename is None or str(exc.filename) in {str(n) for n in names}


def _first_file_above(path: Path) -> Path | None:
    """The nearest existing ancestor of ``path`` that is not a folder (``a.csv`` in ``a.csv/p.csv``)."""
    for parent in path.parents:
        try:
            st = os.stat(parent)
        except OSError:
            continue
        return None if stat.S_ISDIR(st.st_mode) else parent
    return None


def _kind(mode: int) -> str:
    return ("a folder" if stat.S_ISDIR(mode) else "a block device" if stat.S_ISBLK(mode)
            else "a socket" if stat.S_ISSOCK(mode) else "not a regular file")


def output_target(path: str | os.PathLike[str]) -> tuple[str, Path]:
    """What writing to ``path`` means, looked at with ``os.lstat`` before anything is written.

    Returns ``("file", target)``: a regular file (new or existing) written atomically at ``target``
    (``path`` itself, or the regular file a symbolic link at ``path`` resolves to: the link is kept and
    its target replaced); ``("stream", path)``: a character device or a FIFO (``/dev/null``, a tty, a
    named pipe), written directly, with no temporary file and no rename, so the node is never replaced;
    or ``("fd", path)``: an open descriptor of this process named by ``/dev/stdout``, ``/dev/fd/N``,
    ``/proc/self/fd/N`` (or a link to one), written through a copy of that descriptor, as ``-o -`` is.

    Raises :class:`~finplan.errors.OutputPathError` for a folder, a block device, a socket, a symbolic
    link to a missing file (not followed: it could create a file anywhere) and a path under a file.
    """
    p = Path(path)
    n = _fd_of(p)
    if n is not None:
        try:
            os.fstat(n)
        except OSError as exc:
            raise OutputPathError(f"{p}: descriptor {n} is not open ({exc.strerror})") from None
        return "fd", p
    try:
        st = os.lstat(p)
    except FileNotFoundError:
        above = _first_file_above(p)
        if above is not None:
            raise OutputPathError(f"{p}: {above} is a file, not a folder") from None
        return "file", p
    except NotADirectoryError:
        above = _first_file_above(p)
        raise OutputPathError(f"{p}: {above if above is not None else 'a parent'} is a file, not a folder") from None
    except OSError as exc:
        raise output_error(p, "cannot look at the output path", exc) from None
    link = ""
    if stat.S_ISLNK(st.st_mode):
        try:
            st = os.stat(p)
        except FileNotFoundError:
            raise OutputPathError(f"{p}: is a symbolic link to a missing file ({os.readlink(p)}); "
                                  "not followed, nothing was written") from None
        except OSError as exc:
            raise output_error(p, "cannot follow the symbolic link", exc) from None
        if stat.S_ISREG(st.st_mode):
            real = Path(os.path.realpath(p))
            try:
                rst = os.stat(real)
            except OSError:
                rst = None
            if rst is not None and (rst.st_dev, rst.st_ino) == (st.st_dev, st.st_ino):
                return "file", real
            return "stream", p  # a link resolved by the kernel only (/proc/self/fd/N): written through as is
        link = "a symbolic link to "
    if stat.S_ISREG(st.st_mode):
        return "file", p
    if stat.S_ISCHR(st.st_mode) or stat.S_ISFIFO(st.st_mode):
        return "stream", p
    what = _kind(st.st_mode)
    expected = ", expected a file" if stat.S_ISDIR(st.st_mode) else \
        " (only a regular file, a character device or a pipe is written); nothing was written"
    raise OutputPathError(f"{p}: is {link}{what}{expected}")


def _describe(mode: int) -> str:
    return ("a file" if stat.S_ISREG(mode) else "a character device" if stat.S_ISCHR(mode)
            else "a pipe" if stat.S_ISFIFO(mode) else _kind(mode))


def _writable_ancestor(p: Path, what: str) -> None:
    """Refuse a new ``p`` whose nearest existing folder cannot be written (root may write anywhere)."""
    for parent in p.parents:
        if parent.exists():
            if not os.access(parent, os.W_OK | os.X_OK):
                raise OutputPathError(f"{p}: cannot create {what} in {parent} (Permission denied)")
            return


def same_file(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    """True when ``a`` and ``b`` are one file: the same inode (hard or symbolic links included) or, when
    either is missing, the same resolved path."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def input_files(obj: object, prefix: str = "") -> list[tuple[str, Path]]:
    """The files a validated spec reads: ``(dotted key, path)`` for every :class:`~pathlib.Path` in the
    dataclass tree ``obj`` (a recipe: ``surface``, ``path.file``, ``process.actuator.model``...), plus the
    recipe file itself (``source``) and a ``.urdf`` robot model when they are files."""
    import dataclasses

    out: list[tuple[str, Path]] = []
    source = getattr(obj, "source", None) if not prefix else None
    if isinstance(source, (str, os.PathLike)) and os.path.isfile(source):
        out.append(("the recipe", Path(source)))

    def walk(value: object, key: str, depth: int) -> None:
        if depth > 12:
            return
        if isinstance(value, Path):
            out.append((key, value))
        elif isinstance(value, str):
            if key.endswith(".model") and value.lower().endswith(".urdf") and os.path.isfile(value):
                out.append((key, Path(value)))
        elif dataclasses.is_dataclass(value) and not isinstance(value, type):
            for f in dataclasses.fields(value):
                if f.metadata.get("internal") or f.name in ("raw", "source", "base_dir"):
                    continue
                walk(getattr(value, f.name), f"{key}.{f.name}" if key else f.name, depth + 1)
        elif isinstance(value, (list, tuple)):
            for i, item in enumerate(value):
                walk(item, f"{key}[{i}]", depth + 1)
        elif isinstance(value, dict):
            for k, item in value.items():
                walk(item, f"{key}.{k}" if key else str(k), depth + 1)

    walk(obj, prefix, 0)
    return out


def refuse_input(path: str | os.PathLike[str], inputs: Iterable[tuple[str, str | os.PathLike[str]]],
                 option: str = "--output") -> None:
    """Refuse an output ``path`` that is one of the command's own inputs (same inode or same resolved path):
    :class:`~finplan.errors.OutputPathError` (exit 2), before anything is written."""
    for label, src in inputs:
        if src is not None and same_file(path, src):
            where = label if label.startswith("the ") else f"the recipe's {label}"
            raise OutputPathError(f"{option} {path}: names an input of this command ({where}, {src}); "
                                  "nothing was written")


def check_output_path(path: str | os.PathLike[str], inputs: Iterable[tuple[str, str | os.PathLike[str]]] = (),
                      option: str = "--output") -> None:
    """Check an output file before any work: what :func:`atomic_write` would refuse (a folder, a block device,
    a dangling link, a path under a file), a folder it cannot create the file in, and the command's own
    inputs (:func:`refuse_input`).  Raises :class:`~finplan.errors.OutputPathError` (exit 2)."""
    kind, target = output_target(path)
    if kind == "file" and not target.exists():
        _writable_ancestor(target, "the file")
    refuse_input(path, inputs, option)


def check_output_dir(path: str | os.PathLike[str], what: str = "run folder",
                     inputs: Iterable[tuple[str, str | os.PathLike[str]]] = (), option: str = "--output") -> None:
    """Check an output folder before any work: it is a folder (or a symbolic link to one) or can be made
    (no file above it, a writable folder to make it in), and it is none of ``inputs``.  Raises
    :class:`~finplan.errors.OutputPathError` (exit 2): ``-o`` naming a file or ``/dev/full`` is refused
    before the run, not after it."""
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        if os.path.islink(p):
            raise OutputPathError(f"{p}: is a symbolic link to a missing folder ({os.readlink(p)}); "
                                  f"expected a {what}") from None
        above = _first_file_above(p)
        if above is not None:
            raise OutputPathError(f"{p}: {above} is a file, not a folder") from None
        _writable_ancestor(p, f"the {what}")
        refuse_input(p, inputs, option)
        return
    except NotADirectoryError:
        above = _first_file_above(p)
        raise OutputPathError(f"{p}: {above if above is not None else 'a parent'} is a file, not a folder") from None
    except OSError as exc:
        raise output_error(p, f"cannot look at the {what}", exc) from None
    if not stat.S_ISDIR(st.st_mode):
        raise OutputPathError(f"{p}: is {_describe(st.st_mode)}, expected a {what} (a folder)")
    if not os.access(p, os.W_OK | os.X_OK):
        raise OutputPathError(f"{p}: cannot write in the {what} (Permission denied)")
    refuse_input(p, inputs, option)


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str], mode: str = "w", *, encoding: str | None = "utf-8",
                 newline: str | None = None) -> Iterator[IO]:
    """Write to a temporary file beside ``path`` and rename it over ``path`` on success.

    If the body raises, the temporary file is removed and ``path`` is untouched
    (an existing file there is not lost).

    What ``path`` is decides how it is written (:func:`output_target`): a regular
    file or a new name atomically, keeping an existing file's permission bits; a
    symbolic link to a regular file by writing its target atomically (the link
    stays); a character device or a FIFO (``-o /dev/null``, ``-o /dev/stdout``)
    directly, never replaced by a regular file.  A folder, a block device, a
    socket, a dangling link or a path under a file is refused.  OS errors become
    one line ``<path>: <what failed> (<strerror>)``: :class:`OutputPathError`
    (exit 2) or :class:`WriteError` (exit 1).
    """
    path = Path(path)
    kind, target = output_target(path)
    binary = "b" in mode
    text_args = {} if binary else {"encoding": encoding, "newline": newline}
    if kind in ("stream", "fd"):
        yield from _write_stream(path, mode, text_args, _fd_of(path) if kind == "fd" else None)
        return
    parent = target.parent
    if not parent.exists():
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise output_error(path, f"cannot create the folder {parent}", exc) from None
    try:
        old_mode = stat.S_IMODE(os.stat(target).st_mode)
    except OSError:
        old_mode = 0o666 & ~_umask()  # mkstemp makes 0600; give a new file the usual mode
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=parent)
    except OSError as exc:
        raise output_error(path, f"cannot create a file in {parent}", exc) from None
    try:
        os.chmod(tmp, old_mode)
        with os.fdopen(fd, mode, **text_args) as fh:
            try:
                yield fh
                fh.flush()
                os.fsync(fh.fileno())
            except BaseException as exc:
                if _ours(exc, tmp, path, target):
                    raise output_error(path, "cannot write", exc) from None
                raise
        try:
            os.replace(tmp, target)
        except OSError as exc:
            raise output_error(path, "cannot replace the file", exc) from None
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if _ours(exc, tmp, path, target):  # the close's last flush (disk full)
            raise output_error(path, "cannot write", exc) from None
        raise


_FD_PATH = re.compile(r"^/(?:proc/self|dev)/fd/(\d+)$")


def _fd_of(path: Path) -> int | None:
    """N when ``path`` is, or links to, ``/proc/self/fd/N`` or ``/dev/fd/N`` (``/dev/stdout`` is one)."""
    p = os.path.abspath(path)
    for _ in range(40):  # the kernel's own bound on a chain of links
        m = _FD_PATH.match(p)
        if m:
            return int(m.group(1))
        if not os.path.islink(p):
            return None
        try:
            p = os.path.normpath(os.path.join(os.path.dirname(p), os.readlink(p)))
        except OSError:
            return None
    return None


def _write_stream(path: Path, mode: str, text_args: dict, fd_number: int | None = None) -> Iterator[IO]:
    """The body of :func:`atomic_write` for a character device or FIFO: opened as it is (no O_CREAT, so a
    node removed meanwhile is not replaced by a file), no temporary file, no rename.  ``fd_number``: an open
    descriptor of this process (``/dev/stdout``), written through a duplicate of it, in order with what
    Python already buffered for it."""
    try:
        if fd_number is not None:
            for std in (sys.stdout, sys.stderr):
                with contextlib.suppress(AttributeError, OSError, ValueError):
                    if std.fileno() == fd_number:
                        std.flush()
            fd = os.dup(fd_number)
        else:
            fd = os.open(path, os.O_WRONLY | os.O_NOCTTY | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise output_error(path, "cannot open for writing", exc) from None
    try:
        if fd_number is None and stat.S_ISREG(os.fstat(fd).st_mode):  # swapped for a file since output_target
            raise OutputPathError(f"{path}: became a regular file while it was being opened; nothing was written")
        fh = os.fdopen(fd, mode.replace("x", "w").replace("a", "w"), **text_args)
    except BaseException:
        os.close(fd)
        raise
    try:
        with fh:
            try:
                yield fh
                fh.flush()  # a device has no fsync (EINVAL); what it took is final
            except BaseException as exc:
                if _ours(exc, path):
                    raise output_error(path, "cannot write", exc) from None
                raise
    except OSError as exc:  # the close's last flush
        if _ours(exc, path):
            raise output_error(path, "cannot write", exc) from None
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_chunks(fh: IO, chunks: Iterable[bytes]) -> None:
    """Write the byte ``chunks`` to the binary file ``fh`` in order, each write overlapping the making of
    the next one.

    The writes run on one writer thread (a write's system call runs without the GIL, and so does the
    compiled CSV formatter that makes the chunks), at most one chunk ahead of the maker; an error of a
    write is raised here, at the next chunk, and one of the maker after the pending write has ended.
    On a regular file the disk write of each chunk is started as it is written (:func:`start_writeback`),
    so the fsync that ends an atomic write has little left to wait for.
    """
    from concurrent.futures import ThreadPoolExecutor

    writeback = start_writeback(fh)

    def put(chunk: bytes) -> None:
        fh.write(chunk)
        if writeback is not None:
            fh.flush()
            writeback()

    with ThreadPoolExecutor(1, thread_name_prefix="finplan-write") as pool:
        pending = None
        for chunk in chunks:
            if pending is not None:
                pending.result()
            pending = pool.submit(put, chunk)
        if pending is not None:
            pending.result()


#: sync_file_range(2)'s SYNC_FILE_RANGE_WRITE: start the write-out of dirty pages, do not wait for it
_SYNC_FILE_RANGE_WRITE = 2


def start_writeback(fh: IO) -> "Callable[[], None] | None":
    """A call that starts writing ``fh``'s dirty pages to disk without waiting (Linux ``sync_file_range``),
    or None (not a regular file, not Linux, no such call).

    A large file fsynced only at its end waits for all of it there (0.06-0.15 s for the 153 MB
    order-8 trajectory CSV on this machine); started chunk by chunk while the next chunk is being
    made, the final fsync finds it written.  Durability is the fsync's, unchanged.
    """
    if not sys.platform.startswith("linux"):
        return None
    try:
        fd = fh.fileno()
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return None
        import ctypes

        call = ctypes.CDLL(None, use_errno=True).sync_file_range
    except (AttributeError, OSError, ValueError):  # no descriptor, or a libc without the call
        return None
    call.argtypes = (ctypes.c_int, ctypes.c_longlong, ctypes.c_longlong, ctypes.c_uint)
    call.restype = ctypes.c_int

    def writeback() -> None:
        call(fd, 0, 0, _SYNC_FILE_RANGE_WRITE)  # offset 0, length 0: the whole file; a failure only loses the head start

    return writeback


class WritebackFile:
    """A binary file wrapper for writers that write through ``write`` (pyarrow's Parquet writer): every
    :data:`WRITEBACK_BYTES` written, the disk write of what was written so far is started
    (:func:`start_writeback`).  Everything else is the wrapped file's."""

    def __init__(self, fh: IO) -> None:
        self._fh = fh
        self._writeback = start_writeback(fh)
        self._since = 0

    def write(self, data: Any) -> int:
        n = self._fh.write(data)
        if self._writeback is not None:
            self._since += len(memoryview(data).cast("B"))
            if self._since >= WRITEBACK_BYTES:
                self._fh.flush()
                self._writeback()
                self._since = 0
        return n

    def __getattr__(self, name: str) -> Any:
        return getattr(self._fh, name)


#: bytes written between two starts of a write-out by :class:`WritebackFile`
WRITEBACK_BYTES = 1 << 22


def write_beside_gate(path: str | os.PathLike[str], mode: str, write: "Callable[[IO], Any]",
                      gate: "Callable[[], Any]") -> None:
    """``write(fh)`` to ``path`` (:func:`atomic_write`) with the check ``gate()`` it must pass.

    To a regular file, the temporary file is written on a second thread while the gate runs on this one
    (:func:`finplan.threads.beside`); the file takes ``path``'s name only after both ended well, so a
    failed gate leaves ``path`` as it was.  To a device, a FIFO or a descriptor (written directly, with no
    temporary file), the gate runs first and nothing is opened or written before it passed.
    """
    from .threads import beside

    kind, _ = output_target(path)
    if kind != "file":
        gate()
        with atomic_write(path, mode) as fh:
            write(fh)
        return
    with atomic_write(path, mode) as fh:
        try:
            regular = stat.S_ISREG(os.fstat(fh.fileno()).st_mode)
        except (AttributeError, OSError, ValueError):
            regular = False
        if not regular:  # the path became a device since it was looked at: the gate first after all
            gate()
            write(fh)
            return
        beside(lambda: write(fh), gate)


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
