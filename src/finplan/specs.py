"""Schema machinery: strict, typed, frozen recipe sections from plain YAML data.

A recipe section is a frozen dataclass whose fields carry their rules in
metadata (see :func:`spec_field`).  :func:`build` turns a plain mapping into an
instance, rejecting unknown keys (with a did-you-mean suggestion), wrong types,
non-finite numbers and values outside their bounds; every error names the key
path and, where the YAML gives it, the line.  :func:`json_schema` derives a
JSON Schema from the same classes so editors can complete recipes.

Supported field types: ``float``, ``int``, ``bool``, ``str``, ``Path``
(resolved relative to the recipe's folder), ``Literal[...]``, ``X | None``,
``tuple[X, ...]``, ``tuple[X, Y, ...]`` (fixed length), ``dict[str, X]``,
``Any`` (passed through as plain data) and nested section dataclasses.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import types
import typing
from dataclasses import MISSING, dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Mapping

from .errors import RecipeError

__all__ = ["spec_field", "build", "json_schema", "to_plain", "BuildContext", "SpecIssue", "RegistryNames"]


@dataclass(frozen=True)
class RegistryNames:
    """The names a text field may take: the keys of a registry, imported on first use.

    kind : what the names are, for messages ("controller" -> "unknown controller 'x'").
    registry : ``"module:attribute"`` of a mapping (or any iterable) of names,
        e.g. ``"finplan.control.controllers:CONTROLLERS"``; it is imported only
        when a recipe is validated or the schema is built, so importing the spec
        classes stays light, and the registry stays the one list of names.
    """

    kind: str
    registry: str

    def names(self) -> list[str]:
        import importlib

        module, _, attr = self.registry.partition(":")
        return sorted(str(n) for n in getattr(importlib.import_module(module), attr))


def spec_field(default: Any = MISSING, *, doc: str = "", gt: float | None = None, ge: float | None = None,
               lt: float | None = None, le: float | None = None, min_len: int | None = None,
               max_len: int | None = None, choices: RegistryNames | None = None,
               default_factory: Callable[[], Any] | Any = MISSING) -> Any:
    """A dataclass field with validation rules and a description for the schema.

    ``gt``/``ge``/``lt``/``le`` bound numbers (every number inside tuples too);
    ``min_len``/``max_len`` bound the length of tuples and dicts; ``choices``
    restricts text (every text inside tuples too) to a registry's names, checked
    when the recipe is loaded and listed as the schema's ``enum``.
    """
    meta = {"doc": doc, "gt": gt, "ge": ge, "lt": lt, "le": le, "min_len": min_len, "max_len": max_len,
            "choices": choices}
    if default_factory is not MISSING:
        return field(default_factory=default_factory, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass
class SpecIssue:
    """One validation problem: where (dotted key) and what."""

    key: str
    message: str


@dataclass
class BuildContext:
    """What :func:`build` needs besides the data.

    source : name shown in messages (the recipe file).
    base_dir : folder that relative paths resolve against.
    lines : key path tuple -> 1-based line in the YAML source.
    cwd_keys : dotted keys whose relative paths resolve against the working
        directory instead (values given with ``--set`` on the command line).
    override_keys : dotted keys that came from ``--set`` (named in messages).
    """

    source: str = "<recipe>"
    base_dir: Path = field(default_factory=Path.cwd)
    lines: dict[tuple[str, ...], int] = field(default_factory=dict)
    cwd_keys: frozenset[str] = frozenset()
    override_keys: frozenset[str] = frozenset()
    error_cls: type[Exception] = RecipeError

    def error(self, path: tuple[Any, ...], message: str) -> Exception:
        key = dotted(path)
        line = None
        p = tuple(str(x) for x in path)
        while p and line is None:
            line = self.lines.get(p)
            p = p[:-1]
        where = self.source + (f":{line}" if line is not None else "")
        if any(key == k or key.startswith(k + ".") or key.startswith(k + "[") for k in self.override_keys):
            where = f"{self.source} (--set {key.split('[')[0]})"
        return self.error_cls(f"{where}: {key or '<top>'}: {message}")


def dotted(path: tuple[Any, ...]) -> str:
    out = ""
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _show(value: Any) -> str:
    text = repr(value) if isinstance(value, str) else str(value)
    return text if len(text) <= 60 else text[:57] + "..."


#: the resolved field types of each spec class (typing.get_type_hints evaluates the string annotations again
#: at every call: 0.3 ms a class, 56 ms of a campaign's 18 run recipes)
_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    hints = _HINTS.get(cls)
    if hints is None:
        hints = _HINTS[cls] = typing.get_type_hints(cls)
    return hints


def _is_optional(tp: Any) -> tuple[bool, Any]:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) != len(typing.get_args(tp)):
            inner = args[0] if len(args) == 1 else typing.Union[tuple(args)]
            return True, inner
    return False, tp


_YAML11_EXP = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def _check_bounds(value: float, meta: Mapping[str, Any], path: tuple, ctx: BuildContext) -> None:
    gt, ge, lt, le = meta.get("gt"), meta.get("ge"), meta.get("lt"), meta.get("le")
    if gt is not None and not value > gt:
        raise ctx.error(path, f"must be > {gt:g}, got {_show(value)}")
    if ge is not None and not value >= ge:
        raise ctx.error(path, f"must be >= {ge:g}, got {_show(value)}")
    if lt is not None and not value < lt:
        raise ctx.error(path, f"must be < {lt:g}, got {_show(value)}")
    if le is not None and not value <= le:
        raise ctx.error(path, f"must be <= {le:g}, got {_show(value)}")


def _convert(tp: Any, value: Any, path: tuple, ctx: BuildContext, meta: Mapping[str, Any]) -> Any:
    optional, inner = _is_optional(tp)
    if value is None:
        if optional or tp is Any:
            return None
        raise ctx.error(path, "must not be empty (null)")
    tp = inner
    origin = typing.get_origin(tp)
    if tp is Any:
        return to_plain(value)
    if dataclasses.is_dataclass(tp):
        return build(tp, value, ctx, path)
    if tp is bool:
        if not isinstance(value, bool):
            raise ctx.error(path, f"must be true or false, got {_show(value)}")
        return value
    if tp is float:
        if isinstance(value, str) and _YAML11_EXP.fullmatch(value.strip()):
            value = float(value)  # PyYAML (YAML 1.1) reads 1e9 as text; YAML 1.2 and people read a number
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ctx.error(path, f"must be a number, got {_show(value)}")
        value = float(value)
        if not math.isfinite(value):
            raise ctx.error(path, f"must be a finite number, got {value}")
        _check_bounds(value, meta, path, ctx)
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ctx.error(path, f"must be an integer, got {_show(value)}")
        if isinstance(value, float):
            if not (math.isfinite(value) and value.is_integer()):
                raise ctx.error(path, f"must be an integer, got {_show(value)}")
            value = int(value)
        _check_bounds(value, meta, path, ctx)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ctx.error(path, f"must be text, got {_show(value)}")
        choices = meta.get("choices")
        if choices is not None:
            names = choices.names()
            if value not in names:
                from .errors import unknown_name

                raise ctx.error(path, str(unknown_name(choices.kind, value, names)))
        return value
    if tp is Path:
        if not isinstance(value, str) or not value.strip():
            raise ctx.error(path, f"must be a file path, got {_show(value)}")
        p = Path(value).expanduser()
        if not p.is_absolute():
            base = Path.cwd() if dotted(path) in ctx.cwd_keys else ctx.base_dir
            p = base / p
        return Path(_normpath(p))
    if origin is Literal:
        choices = typing.get_args(tp)
        if value not in choices:
            close = difflib.get_close_matches(str(value), [str(c) for c in choices], n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ctx.error(path, f"must be one of {', '.join(map(str, choices))}, got {_show(value)}{hint}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
            raise ctx.error(path, f"must be a list, got {_show(value)}")
        n_min, n_max = meta.get("min_len"), meta.get("max_len")
        if len(args) == 2 and args[1] is Ellipsis:
            if n_min is not None and len(value) < n_min:
                raise ctx.error(path, f"must have at least {n_min} items, got {len(value)}")
            if n_max is not None and len(value) > n_max:
                raise ctx.error(path, f"must have at most {n_max} items, got {len(value)}")
            return tuple(_convert(args[0], v, path + (i,), ctx, meta) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ctx.error(path, f"must have {len(args)} items, got {len(value)}")
        return tuple(_convert(a, v, path + (i,), ctx, meta) for i, (a, v) in enumerate(zip(args, value)))
    if origin is dict:
        key_tp, val_tp = typing.get_args(tp)
        if not isinstance(value, Mapping):
            raise ctx.error(path, f"must be a mapping, got {_show(value)}")
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ctx.error(path, f"keys must be text, got {_show(k)}")
            out[k] = _convert(val_tp, v, path + (k,), ctx, meta)
        return out
    raise TypeError(f"unsupported spec type {tp!r} at {dotted(path)}")  # a bug in a spec class


def _normpath(p: Path) -> str:
    import os

    return os.path.normpath(str(p))


def build(cls: type, data: Any, ctx: BuildContext | None = None, path: tuple[Any, ...] = ()) -> Any:
    """Validate ``data`` (a plain mapping) into a frozen instance of ``cls``."""
    ctx = ctx or BuildContext()
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ctx.error(path, f"must be a mapping of keys to values, got {_show(data)}")
    hints = _hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init and not f.metadata.get("internal")}
    for key in data:
        if key not in fields:
            close = difflib.get_close_matches(str(key), list(fields), n=1, cutoff=0.5)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            where = dotted(path) or "the recipe"
            raise ctx.error(path + (key,), f"unknown key '{key}' in {where}{hint}; known: {', '.join(fields)}")
    kwargs = {}
    for name, f in fields.items():
        if name in data:
            kwargs[name] = _convert(hints[name], data[name], path + (name,), ctx, f.metadata)
        elif f.default is MISSING and f.default_factory is MISSING:
            raise ctx.error(path + (name,), "missing required key")
    obj = cls(**kwargs)
    check = getattr(obj, "check", None)
    if callable(check):
        for issue in check() or ():
            raise ctx.error(path + tuple(issue.key.split(".")), issue.message)
    return obj


def to_plain(obj: Any) -> Any:
    """Turn section instances (and tuples, Paths) back into plain YAML-able data."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if not f.metadata.get("internal")}
    if isinstance(obj, Mapping):
        return {str(k): to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalars
        return obj.item()
    return obj


def json_schema(cls: type, title: str | None = None) -> dict[str, Any]:
    """A JSON Schema (draft 2020-12) for the section class ``cls``."""
    schema = _schema_for_class(cls)
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    if title:
        schema["title"] = title
    return schema


def _schema_for_class(cls: type) -> dict[str, Any]:
    hints = _hints(cls)
    props: dict[str, Any] = {}
    required = []
    for f in dataclasses.fields(cls):
        if not f.init or f.metadata.get("internal"):
            continue
        s = _schema_for_type(hints[f.name], f.metadata)
        if f.metadata.get("doc"):
            s["description"] = f.metadata["doc"]
        if f.default is not MISSING:
            d = to_plain(f.default)
            if d is not None or "anyOf" in s:
                s["default"] = d
        elif f.default_factory is not MISSING:
            s["default"] = to_plain(f.default_factory())
        else:
            required.append(f.name)
        props[f.name] = s
    out: dict[str, Any] = {"type": "object", "properties": props, "additionalProperties": False}
    if cls.__doc__:
        out["description"] = cls.__doc__.strip().splitlines()[0]
    if required:
        out["required"] = required
    return out


def _schema_for_type(tp: Any, meta: Mapping[str, Any]) -> dict[str, Any]:
    optional, inner = _is_optional(tp)
    if optional:
        return {"anyOf": [_schema_for_type(inner, meta), {"type": "null"}]}
    origin = typing.get_origin(tp)
    if tp is Any:
        return {}
    if dataclasses.is_dataclass(tp):
        return _schema_for_class(tp)
    if tp is bool:
        return {"type": "boolean"}
    if tp in (float, int):
        s: dict[str, Any] = {"type": "number" if tp is float else "integer"}
        for key, name in (("gt", "exclusiveMinimum"), ("ge", "minimum"), ("lt", "exclusiveMaximum"),
                          ("le", "maximum")):
            if meta.get(key) is not None:
                s[name] = meta[key]
        return s
    if tp is str:
        if meta.get("choices") is not None:
            return {"type": "string", "enum": meta["choices"].names()}
        return {"type": "string"}
    if tp is Path:
        return {"type": "string", "format": "path"}
    if origin is Literal:
        return {"enum": list(typing.get_args(tp))}
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            s = {"type": "array", "items": _schema_for_type(args[0], meta)}
            if meta.get("min_len") is not None:
                s["minItems"] = meta["min_len"]
            if meta.get("max_len") is not None:
                s["maxItems"] = meta["max_len"]
            return s
        return {"type": "array", "prefixItems": [_schema_for_type(a, meta) for a in args],
                "minItems": len(args), "maxItems": len(args)}
    if origin is dict:
        return {"type": "object", "additionalProperties": _schema_for_type(typing.get_args(tp)[1], meta)}
    raise TypeError(f"unsupported spec type {tp!r}")
