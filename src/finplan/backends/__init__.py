"""Run backends, found through the entry-point group ``finplan.backends``.

The built-ins (``sim``, ``gcode``) are declared in finplan's own
``pyproject.toml`` exactly as a third-party package declares its backend (see
``docs/backends.md``)::

    [project.entry-points."finplan.backends"]
    mybackend = "mypkg.backend:MyBackend"

>>> from finplan.backends import discover, get_backend      # doctest: +SKIP
>>> [(b.name, b.available) for b in discover()]             # doctest: +SKIP
[('gcode', True), ('sim', True)]
>>> backend = get_backend("sim")                            # doctest: +SKIP

An entry point that fails to import (a missing optional dependency, a bug in
the plugin) is listed as unavailable with the reason and does not hide the
others.  :func:`dispatch` is the one gate every run goes through: it checks
the plan against the machine limits and refuses a backend that moves hardware
without ``execute``, before the backend is asked to act.
"""

from __future__ import annotations

import functools
import os
import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable

from ..errors import BackendError, InputError, unknown_name
from .base import Backend, Capabilities, RunOptions, RunResult

if TYPE_CHECKING:  # pragma: no cover
    from ..planning import Plan

__all__ = ["GROUP", "BackendInfo", "BackendUnavailableError", "discover", "get_backend", "backend_names",
           "effective_capabilities", "dispatch", "Backend", "Capabilities", "RunOptions", "RunResult"]

#: the entry-point group backends register under
GROUP = "finplan.backends"


class BackendUnavailableError(InputError):
    """A backend that is installed but cannot be loaded (the reason says why)."""


@dataclass(frozen=True)
class BackendInfo:
    """One installed backend, as ``finplan backends list`` shows it.

    name : entry-point name (what ``--backend`` takes).
    target : the entry point's ``module:attribute``.
    origin : distribution that declares it (``name version``), or where it was registered.
    version : the backend's own ``version`` attribute, else its distribution's version.
    capabilities : what it can do (None when unavailable).
    available : False when it failed to load.
    reason : why it is unavailable (one line), else None.
    """

    name: str
    target: str
    origin: str
    version: str
    capabilities: Capabilities | None
    available: bool
    reason: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "version": self.version, "origin": self.origin, "target": self.target,
                "capabilities": self.capabilities.names() if self.capabilities else [],
                "available": self.available, "reason": self.reason}


def _path_key() -> tuple[tuple[str, int], ...]:
    """sys.path with each folder's modification time: it changes when a distribution is installed in (or
    removed from) a folder on the path, or the path itself changes."""
    key = []
    for p in sys.path:
        try:
            key.append((p, os.stat(p or ".").st_mtime_ns))
        except (OSError, TypeError, ValueError):
            key.append((str(p), -1))
    return tuple(key)


_EP_CACHE: dict[tuple[tuple[str, int], ...], list[Any]] = {}


def _entry_points() -> list[Any]:
    """The ``finplan.backends`` entry points, the first distribution on sys.path winning for a name; looked up
    again only when sys.path or a folder on it has changed (a scan of the installed distributions costs
    about 10 ms, which every run of a campaign paid)."""
    key = _path_key()
    hit = _EP_CACHE.get(key)
    if hit is not None:
        return list(hit)
    from importlib.metadata import entry_points

    seen: dict[str, Any] = {}
    for ep in entry_points(group=GROUP):
        # the first distribution on sys.path wins, as the import system would
        seen.setdefault(ep.name, ep)
    found = [seen[k] for k in sorted(seen)]
    _EP_CACHE.clear()
    _EP_CACHE[key] = found
    return list(found)


def _origin(ep: Any) -> tuple[str, str]:
    dist = getattr(ep, "dist", None)
    if dist is None:
        return "unknown distribution", ""
    name = dist.metadata["Name"] if dist.metadata else "?"
    return f"{name} {dist.version}", str(dist.version)


def _reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return f"{type(exc).__name__}: {text}"


def _instantiate(obj: Any, name: str) -> Backend:
    # a class or a factory function is called with no arguments; an instance is used as is
    backend = obj() if isinstance(obj, type) or (callable(obj) and not hasattr(obj, "run")) else obj
    for attr in ("run", "capabilities"):
        if not hasattr(backend, attr):
            raise TypeError(f"backend '{name}' has no '{attr}' (see docs/backends.md)")
    if not isinstance(getattr(backend, "capabilities"), Capabilities):
        raise TypeError(f"backend '{name}': capabilities must be a finplan.backends.Capabilities")
    return backend


@functools.lru_cache(maxsize=None)
def _load(name: str, target: str) -> Backend:
    for ep in _entry_points():
        if ep.name == name and ep.value == target:
            return _instantiate(ep.load(), name)
    raise LookupError(name)  # pragma: no cover - discovery changed under us


def discover() -> list[BackendInfo]:
    """Every backend declared in the ``finplan.backends`` group, loaded or with the reason it failed."""
    out = []
    for ep in _entry_points():
        origin, dist_version = _origin(ep)
        try:
            backend = _load(ep.name, ep.value)
        except Exception as exc:  # noqa: BLE001 - a broken plugin must not break the others
            out.append(BackendInfo(ep.name, ep.value, origin, dist_version, None, False, _reason(exc)))
            continue
        version = str(getattr(backend, "version", "") or dist_version)
        out.append(BackendInfo(ep.name, ep.value, origin, version, backend.capabilities, True))
    return out


def backend_names() -> list[str]:
    """Names of every declared backend (available or not)."""
    return [ep.name for ep in _entry_points()]


def get_backend(name: str) -> Backend:
    """The backend registered as ``name``.

    Raises :class:`~finplan.errors.UnknownNameError` (listing the known ones)
    for a name nobody registered and :class:`BackendUnavailableError` with the
    reason for one that fails to load.
    """
    eps = {ep.name: ep for ep in _entry_points()}
    if name not in eps:
        raise unknown_name("backend", name, list(eps) or ["(none installed)"])
    ep = eps[name]
    try:
        return _load(ep.name, ep.value)
    except Exception as exc:  # noqa: BLE001
        raise BackendUnavailableError(
            f"backend '{name}' ({ep.value}) is unavailable: {_reason(exc)}") from None


def effective_capabilities(backend: Backend, options: RunOptions) -> Capabilities:
    """What the backend will do with these options (``capabilities_for(options)`` if it has one)."""
    fn = getattr(backend, "capabilities_for", None)
    caps = fn(options) if callable(fn) else backend.capabilities
    return caps if isinstance(caps, Capabilities) else backend.capabilities


def dispatch(plan: "Plan", backend: Backend, options: RunOptions,
             check: Callable[["Plan"], Any] | None = None) -> RunResult:
    """Run ``plan`` on ``backend`` after the safety gate.

    1. the plan is checked against the recipe's ``machine:`` limits
       (:func:`finplan.limits.enforce_limits`, or ``check``): a violation
       raises :class:`~finplan.errors.LimitError` and nothing is sent;
    2. a backend that moves hardware with these options needs ``options.execute``
       and a ``machine:`` section with at least one limit (else InputError, exit 2);
       one that writes a program or streams, with no limit set, warns
       (:class:`~finplan.limits.UncheckedLimitsWarning`, naming what is unchecked);
    3. the backend runs; anything but a finplan error it raises becomes a
       :class:`~finplan.errors.BackendError` naming the backend.
    """
    from ..errors import FinplanError
    from ..limits import enforce_limits, has_limits, unchecked_limits, warn_unchecked

    (check or enforce_limits)(plan)
    caps = effective_capabilities(backend, options)
    name = getattr(backend, "name", type(backend).__name__)
    if caps.moves_hardware and not options.execute:
        raise InputError(f"backend '{name}' moves real hardware with these options: "
                         f"add --execute to run it (or --dry-run to see what would be sent)")
    machine = plan.recipe.machine
    source = getattr(plan.recipe, "source", "")
    if caps.moves_hardware and not has_limits(machine):
        raise InputError(f"{source}: backend '{name}' moves real hardware and the recipe has no machine: limits "
                         f"({', '.join(unchecked_limits(machine))} unchecked): add a machine: section "
                         f"before --execute; nothing was sent")
    if caps.write_program or caps.stream:
        warn_unchecked(machine, source, f"what backend '{name}' writes")
    try:
        result = backend.run(plan, options)
    except FinplanError:
        raise
    except KeyboardInterrupt:
        raise
    except Exception as exc:
        raise BackendError(f"backend '{name}' failed: {_reason(exc)}") from exc
    if not isinstance(result, RunResult):
        raise BackendError(f"backend '{name}' returned {type(result).__name__}, expected a RunResult")
    if not result.backend:
        result.backend = name
    return result
