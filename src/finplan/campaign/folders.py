"""Run folders and campaign folders: what may be written where, and a run folder written whole or not at all.

A run folder (``finplan run -o DIR``, a campaign's ``runs/<run>/``) is
written in a temporary sibling folder (``.DIR.<random>.part``) and renamed
into place once every file is there: after a failure ``DIR`` holds the earlier
run as it was, or nothing new.  An earlier run in ``DIR`` is replaced whole (an
atomic exchange of the two folders on Linux), so files of two runs never mix.
One exception, for backends that reach a machine: a failed run whose backend
logged what it sent (``stream.log``) keeps that log, in ``DIR`` when ``DIR``
was new or empty, else in a new sibling ``DIR.failed`` (``DIR.failed-2``...),
and the earlier run stays in ``DIR``.

What may be replaced is decided before any work (:func:`check_run_folder`,
:func:`check_campaign_folder`): a new or empty folder, or a folder finplan
wrote of the same kind; any other folder is refused (exit 2), nothing is
touched.  A run folder lists its files in :data:`MANIFEST` (a hidden file), so
the files a backend wrote under its own names are known to be finplan's.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import os
import shutil
import stat
import tempfile
from pathlib import Path
from typing import Any, Iterable, Mapping

from ..errors import FinplanError, OutputPathError

__all__ = ["MANIFEST", "RUN_FILES", "CAMPAIGN_FILES", "check_run_folder", "check_campaign_folder", "new_stage",
           "publish_run", "discard_run", "discard_outputs", "failed_run", "staged", "moved_paths", "clean_stages", "os_error"]

#: the hidden file of a run folder that lists its files (one name a line)
MANIFEST = ".finplan-run"
#: files a run folder holds, whatever wrote it (finplan, the built-in backends, the campaign's picture)
RUN_FILES = frozenset({MANIFEST, "recipe.resolved.yaml", "summary.json", "trace.csv", "backend.log", "stream.log",
                       "program.ngc", "program.script", "run.png"})
#: what a backend writes while it reaches a machine: kept after a failed run
_SENT_LOG = "stream.log"
#: what finplan writes for a finished run (removed from a failed run's kept log folder)
_RESULT_FILES = ("recipe.resolved.yaml", "summary.json", "trace.csv", "backend.log", "run.png")
#: files of a campaign folder that are not the store (the store's own lock and journals are the store's)
CAMPAIGN_FILES = frozenset({".campaign.lock", "campaign.sqlite", "campaign.sqlite-wal", "campaign.sqlite-shm",
                            "campaign.sqlite-journal"})
#: the outputs a campaign writes in its folder: each must be a regular file where it exists
CAMPAIGN_OUTPUTS = ("results.csv", "runs.csv", "measurements.csv", "analysis.txt", "confirmation.json")


def os_error(path: str | os.PathLike[str], what: str, exc: OSError) -> FinplanError:
    """``<path>: <what> (<strerror>)``: exit 2 when the path cannot be used, 1 when the write failed."""
    from ..fileio import output_error

    return output_error(path, what, exc)


def _names(folder: Path) -> list[str]:
    try:
        return sorted(os.listdir(folder))
    except OSError as exc:
        raise os_error(folder, "cannot list the folder", exc) from None


def _shown(names: Iterable[str], n: int = 4) -> str:
    names = list(names)
    return ", ".join(names[:n]) + (f" and {len(names) - n} more" if len(names) > n else "")


def _manifest(folder: Path) -> set[str]:
    try:
        text = (folder / MANIFEST).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return set()
    return {line for line in text.splitlines() if line and "/" not in line}


def check_run_folder(out_dir: str | os.PathLike[str]) -> None:
    """Refuse (:class:`~finplan.errors.OutputPathError`, exit 2) a run folder that a run may not replace.

    Accepted: a new path, an empty folder, or a finplan run folder (every entry a
    regular file that a run writes, or one its :data:`MANIFEST` lists).  Refused: a
    file, a campaign folder, a folder holding anything else (files of yours are
    never replaced).
    """
    out = Path(out_dir)
    try:
        st = os.lstat(out)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise os_error(out, "cannot use it as a run folder", exc) from None
    if not stat.S_ISDIR(st.st_mode):
        raise OutputPathError(f"{out}: is {'a symbolic link' if stat.S_ISLNK(st.st_mode) else 'a file'}, "
                              f"not a folder: give a new or empty folder for the run's files")
    here = Path.cwd().resolve()
    if out.resolve() == here or out.resolve() in here.parents:
        raise OutputPathError(f"{out}: is the current folder (or holds it): give a new or empty folder for the "
                              f"run's files")
    names = _names(out)
    if not names:
        return
    if "campaign.sqlite" in names:
        raise OutputPathError(f"{out}: is a campaign folder (campaign.sqlite), not a run folder: give a new or "
                              f"empty folder")
    known = RUN_FILES | _manifest(out)
    foreign = [n for n in names if n not in known or not stat.S_ISREG(os.lstat(out / n).st_mode)]
    if foreign:
        raise OutputPathError(f"{out}: holds {_shown(foreign)}, not the files of a finplan run: a run replaces "
                              f"its folder whole, so give a new or empty folder (nothing was written)")


def check_campaign_folder(folder: str | os.PathLike[str]) -> None:
    """Refuse (exit 2) a campaign folder that is not new, empty or a campaign's (holding ``campaign.sqlite``),
    or whose outputs (``results.csv``...) are not regular files; before the store is created."""
    out = Path(folder)
    try:
        st = os.stat(out)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise os_error(out, "cannot use it as a campaign folder", exc) from None
    if not stat.S_ISDIR(st.st_mode):
        raise OutputPathError(f"{out}: is a file, not a folder: give a new or empty folder for the campaign")
    names = _names(out)
    if "campaign.sqlite" not in names:
        foreign = [n for n in names if n not in CAMPAIGN_FILES]
        if foreign:
            raise OutputPathError(f"{out}: holds {_shown(foreign)} and no campaign store (campaign.sqlite): "
                                  f"give a new or empty folder, or the folder of a finplan campaign")
        return
    for name in CAMPAIGN_OUTPUTS + ("runs",):
        try:
            mode = os.lstat(out / name).st_mode
        except FileNotFoundError:
            continue
        except OSError as exc:
            raise os_error(out / name, "cannot look at it", exc) from None
        if name == "runs" and not stat.S_ISDIR(mode):
            raise OutputPathError(f"{out / name}: is not a folder; the campaign writes its runs' folders there")
        if name != "runs" and not stat.S_ISREG(mode):
            what = "a folder" if stat.S_ISDIR(mode) else "not a regular file"
            raise OutputPathError(f"{out / name}: is {what}; the campaign writes this file: move it away")


def clean_stages(folder: str | os.PathLike[str]) -> None:
    """Remove the temporary run folders (``.NAME.*.part``) a killed run left in ``folder``; call it only where
    no other run writes (a campaign's ``runs/``, under the campaign's lock)."""
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return
    for e in entries:
        if e.name.startswith(".") and e.name.endswith(".part") and e.is_dir(follow_symlinks=False):
            shutil.rmtree(e.path, ignore_errors=True)


def discard_outputs(folder: str | os.PathLike[str]) -> None:
    """``--restart`` of a campaign: remove what its discarded runs left (``results.csv``... and the run folders
    of ``runs/``); anything that is not a finplan output stays.  Call it under the campaign's lock."""
    out = Path(folder)
    for name in CAMPAIGN_OUTPUTS:
        with contextlib.suppress(OSError):
            if stat.S_ISREG(os.lstat(out / name).st_mode):
                os.unlink(out / name)
    try:
        entries = list(os.scandir(out / "runs"))
    except OSError:
        return
    for e in entries:
        if not e.is_dir(follow_symlinks=False):
            continue
        try:
            check_run_folder(e.path)
        except FinplanError:
            continue
        shutil.rmtree(e.path, ignore_errors=True)


def new_stage(out_dir: str | os.PathLike[str]) -> Path:
    """A new empty temporary folder beside ``out_dir`` (its parents created) for the run's files."""
    out = Path(os.path.abspath(out_dir))
    parent = out.parent
    try:
        mode = stat.S_IMODE(os.stat(out).st_mode)  # an earlier run's folder: its permissions stay
    except OSError:
        mode = 0o777 & ~_umask()  # mkdtemp makes 0700; give a new folder the usual mode
    try:
        parent.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".part", dir=parent))
    except OSError as exc:
        raise os_error(out, f"cannot create a folder in {parent}", exc) from None
    with contextlib.suppress(OSError):
        os.chmod(stage, mode)
    return stage


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _exchange(a: Path, b: Path) -> bool:
    """Swap two existing folders atomically (Linux renameat2 RENAME_EXCHANGE); False where it is unavailable."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (22, 38, 95):  # EINVAL, ENOSYS, EOPNOTSUPP: a file system or kernel without it
        return False
    raise OSError(err, os.strerror(err), str(b))


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _write_manifest(stage: Path) -> None:
    from ..fileio import write_text_atomic

    names = sorted(n for n in os.listdir(stage) if n != MANIFEST)
    write_text_atomic(stage / MANIFEST, "".join(f"{n}\n" for n in names))


def publish_run(stage: Path, out_dir: str | os.PathLike[str]) -> bool:
    """Put the finished run's folder ``stage`` in place at ``out_dir``, replacing an earlier run whole;
    True when it replaced one."""
    out = Path(os.path.abspath(out_dir))
    try:
        _write_manifest(stage)
        _fsync_dir(stage)
        replaced = _replace_folder(stage, out)
    except FinplanError:
        raise
    except OSError as exc:
        raise os_error(out_dir, "cannot put the run folder in place", exc) from None
    _fsync_dir(out.parent)
    return replaced


def _replace_folder(stage: Path, out: Path) -> bool:
    try:
        os.rename(stage, out)  # out new, or an empty folder: replaced atomically
        return False
    except OSError as exc:
        if not out.is_dir() or exc.errno not in (39, 17):  # ENOTEMPTY, EEXIST: out holds an earlier run
            raise
    if _exchange(stage, out):  # stage now holds the earlier run
        shutil.rmtree(stage, ignore_errors=True)
        return True
    old = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".old.part", dir=out.parent))
    os.rename(out, old)  # replaces the empty placeholder
    try:
        os.rename(stage, out)
    except OSError:
        os.rename(old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)
    return True


def discard_run(stage: Path, out_dir: str | os.PathLike[str]) -> Path | None:
    """After a failed run: remove ``stage``, except a log of what was sent to a machine (``stream.log``),
    which is kept (with the program) in ``out_dir`` when it was new or empty, else in ``out_dir.failed``.
    Returns where it was kept, or None.  Never raises."""
    out = Path(os.path.abspath(out_dir))
    try:
        if not (stage / _SENT_LOG).is_file():
            shutil.rmtree(stage, ignore_errors=True)
            return None
        for name in _RESULT_FILES:  # finplan's files of a finished run: never beside a failed one
            with contextlib.suppress(OSError):
                os.unlink(stage / name)
        with contextlib.suppress(OSError, FinplanError):
            _write_manifest(stage)
        with contextlib.suppress(OSError):
            os.rename(stage, out)  # out new or empty
            return out
        for n in range(1, 1000):
            target = out.with_name(f"{out.name}.failed" + ("" if n == 1 else f"-{n}"))
            with contextlib.suppress(OSError):
                os.rename(stage, target)  # fails when target exists and is not empty
                return target
    except Exception:  # noqa: BLE001 - the run's own error is what the user must see
        pass
    return None


def staged(options: Any, stage: Path | None) -> Any:
    """``options`` (a frozen :class:`~finplan.backends.RunOptions`) with the run's folder ``stage``."""
    return options if stage is None else dataclasses.replace(options, out_dir=stage)


def moved_paths(files: Mapping[str, Any], stage: Path, out: Path) -> dict[str, Path]:
    """``files`` with the paths inside the temporary folder ``stage`` pointing into ``out``."""
    moved = {}
    for name, path in files.items():
        p = Path(path)
        try:
            moved[name] = out / p.relative_to(stage)
        except ValueError:
            moved[name] = p
    return moved


def failed_run(exc: BaseException, stage: Path | None, out_dir: str | os.PathLike[str] | None) -> None:
    """After a failed run: nothing of it in ``out_dir``, except a log of what was sent to a machine
    (:func:`discard_run`); ``exc``'s message names ``out_dir``, not the temporary folder, and says where
    such a log went when ``out_dir`` keeps an earlier run."""
    if stage is None or out_dir is None:
        return
    kept = discard_run(stage, out_dir)
    message = str(exc)
    if str(stage) in message:  # a file of the temporary folder: name it as the user knows it
        message = message.replace(str(stage), str(out_dir))
    if kept is not None and kept != Path(os.path.abspath(out_dir)):
        message += f"; {Path(out_dir)} keeps the earlier run, the log of what was sent is {kept / _SENT_LOG}"
    if message != str(exc) and isinstance(exc, (FinplanError, KeyboardInterrupt)):
        with contextlib.suppress(Exception):
            exc.args = (message,)
