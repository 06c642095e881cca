"""Bounded YAML reading: every YAML document finplan reads (recipes, surface specs, factor files, ``--set``).

PyYAML composes aliases as shared nodes, so an "alias bomb" (a few hundred
bytes of anchors, each a list of aliases of the one before) costs nothing to
parse, but any walk of the data that follows the aliases - finplan's
key-to-line map, validation, ``to_plain`` - visits every expanded node: nine
to the eighth, or ten to the ninth.  A self-referencing anchor
(``a: &a [*a]``) makes that walk endless.

:func:`load_yaml` composes the document with an event counter, refuses more
than :data:`MAX_ALIASES` aliases, nesting deeper than :data:`MAX_DEPTH` and
documents whose alias expansion exceeds :data:`MAX_NODES` nodes, and refuses
recursive anchors, all before any data is constructed.  The expanded size is
counted once per distinct node (memoised), so the check costs as much as
parsing.  The nesting bound is checked as each node is entered, so PyYAML's
recursive composer never goes deeper than :data:`MAX_DEPTH` levels (a
100,000-deep ``[[[...]]]`` is refused at level 101, not by a RecursionError).

It is also strict where PyYAML is lenient: a key given twice in one mapping
is an error naming both lines (PyYAML keeps the last value); a lone UTF-16
surrogate (``"\\ud83d"``) is refused (a ``\\uD83D\\uDE00`` pair is joined into its
character, as JSON does); a scalar its tag cannot read (``!!float abc``, an
integer of more than Python's 4,300 digits, ``2020-02-30``) is one line, not a
``ValueError`` from the constructor.
"""

from __future__ import annotations

import re
import sys
from typing import Any

import yaml

from .errors import RecipeError

__all__ = ["MAX_ALIASES", "MAX_DEPTH", "MAX_NODES", "YamlDocument", "load_yaml", "yaml_problem"]

#: most aliases (``*name``) one document may hold; recipes need none
MAX_ALIASES = 1_000
#: most nodes (scalars, lists, mappings) one document may expand to, aliases expanded
MAX_NODES = 1_000_000
#: deepest nesting of lists and mappings
MAX_DEPTH = 100


class _Refused(Exception):
    """Raised inside the loader; turned into the caller's error with the source."""


class _Invalid(Exception):
    """A content error at a known line (duplicate key, bad scalar); shown as ``source:line: message``."""

    def __init__(self, line: int, message: str) -> None:
        super().__init__(message)
        self.line = line


_SURROGATE_PAIR = re.compile("([\ud800-\udbff])([\udc00-\udfff])")
_SURROGATE = re.compile("[\ud800-\udfff]")
#: the scalars a tag's constructor may fail on with a plain Python exception (not a YAMLError)
_SCALAR_FAILURES = (ValueError, KeyError, AttributeError, IndexError, TypeError, OverflowError)


def _join_pair(m: re.Match[str]) -> str:
    hi, lo = ord(m.group(1)), ord(m.group(2))
    return chr(0x10000 + ((hi - 0xD800) << 10) + (lo - 0xDC00))


def _shown(value: str, width: int = 40) -> str:
    if len(value) <= width:
        return repr(value)
    return f"{value[:width // 2]!r}... ({len(value):,} characters)"


class _BoundedLoader(yaml.SafeLoader):
    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self.n_aliases = 0
        self.n_nodes = 0
        self.depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            self.n_aliases += 1
            if self.n_aliases > MAX_ALIASES:
                mark = self.peek_event().start_mark
                raise _Refused(f"line {mark.line + 1}: more than {MAX_ALIASES:,} YAML aliases (*name); "
                               f"write the values out")
            return super().compose_node(parent, index)
        self.n_nodes += 1
        if self.n_nodes > MAX_NODES:
            raise _Refused(f"more than {MAX_NODES:,} YAML nodes")
        self.depth += 1
        try:
            if self.depth > MAX_DEPTH:
                mark = self.peek_event().start_mark
                raise _Refused(f"line {mark.line + 1}: lists and mappings nested more than {MAX_DEPTH} deep")
            return super().compose_node(parent, index)
        finally:
            self.depth -= 1

    def compose_scalar_node(self, anchor: Any) -> Any:
        node = super().compose_scalar_node(anchor)
        if _SURROGATE.search(node.value):
            node.value = _SURROGATE_PAIR.sub(_join_pair, node.value)
            lone = _SURROGATE.search(node.value)
            if lone:
                raise _Invalid(node.start_mark.line + 1,
                               f"a lone UTF-16 surrogate (\\u{ord(lone.group()):04x}) in {_shown(node.value)}: "
                               f"write the character itself (or its \\U0001xxxx escape)")
        return node

    def compose_mapping_node(self, anchor: Any) -> Any:
        node = super().compose_mapping_node(anchor)
        first: dict[tuple[str, str], int] = {}
        for key_node, _ in node.value:
            if not isinstance(key_node, yaml.ScalarNode) or key_node.tag == "tag:yaml.org,2002:merge":
                continue  # a list/map key is refused by the constructor; << merges may repeat keys
            line = key_node.start_mark.line + 1
            key = (key_node.tag, key_node.value)
            if key in first:
                raise _Invalid(line, f"duplicate key {_shown(key_node.value)} (first given at line "
                                     f"{first[key]}): give each key once")
            first[key] = line
        return node

    def construct_object(self, node: Any, deep: bool = False) -> Any:
        if not isinstance(node, yaml.ScalarNode):
            return super().construct_object(node, deep=deep)
        try:
            return super().construct_object(node, deep=deep)
        except _SCALAR_FAILURES as exc:
            raise _Invalid(node.start_mark.line + 1, _scalar_problem(node, exc)) from None


def _scalar_problem(node: yaml.ScalarNode, exc: Exception) -> str:
    """Why a tagged scalar cannot be read, in one line."""
    tag = node.tag.rsplit(":", 1)[-1]
    value = node.value
    digits = sum(c.isdigit() for c in value)
    limit = sys.get_int_max_str_digits() if hasattr(sys, "get_int_max_str_digits") else 0
    if tag == "int" and limit and digits > limit:
        return f"an integer of {digits:,} digits (at most {limit:,})"
    why = f" ({exc})" if tag == "timestamp" and isinstance(exc, ValueError) else ""
    return f"not a valid {tag}: {_shown(value)}{why}"


def _expanded_size(root: yaml.Node) -> int:
    """Nodes of the document with every alias expanded; raises _Refused on a cycle.

    Iterative depth-first walk over distinct nodes, sizes memoised by node id.
    """
    size: dict[int, int] = {}
    on_path: set[int] = set()
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        if done:
            on_path.discard(key)
            size[key] = 1 + sum(size[id(c)] for c in _children(node))
            if size[key] > MAX_NODES:
                raise _Refused(f"line {node.start_mark.line + 1}: YAML aliases expand to more than "
                               f"{MAX_NODES:,} nodes (an alias bomb?)")
            continue
        if key in size:
            continue
        if key in on_path:
            raise _Refused(f"line {node.start_mark.line + 1}: a YAML anchor refers to itself "
                           f"(recursive alias)")
        on_path.add(key)
        stack.append((node, True))
        for child in _children(node):
            ck = id(child)
            if ck in on_path:
                raise _Refused(f"line {child.start_mark.line + 1}: a YAML anchor refers to itself "
                               f"(recursive alias)")
            if ck not in size:
                stack.append((child, False))
    return size[id(root)]


def _children(node: yaml.Node) -> list[yaml.Node]:
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    if isinstance(node, yaml.MappingNode):
        return [n for pair in node.value for n in pair]
    return []


class YamlDocument:
    """A checked YAML document: its data and its composed node graph (for line numbers)."""

    def __init__(self, data: Any, node: yaml.Node | None) -> None:
        self.data = data
        self.node = node


def yaml_problem(exc: yaml.YAMLError) -> str:
    """One line from a PyYAML error: the problem and where."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    return f"{problem} at line {mark.line + 1}, column {mark.column + 1}" if mark else str(problem)


def load_yaml(text: str, source: str, error_cls: type[Exception] = RecipeError, *,
              show_line: bool = True) -> YamlDocument:
    """Parse one YAML document safely and within bounds.

    Raises ``error_cls`` (one line starting with ``source``) for invalid YAML,
    more than one document, too many aliases or nodes, too deep nesting, an
    alias expansion beyond :data:`MAX_NODES` or a recursive anchor; and
    (``source:line: ...``, the line left out when ``show_line`` is false, as
    for a one-line ``--set`` value) for a key given twice in one mapping, a
    lone UTF-16 surrogate in a string, or a scalar its tag cannot read.
    """
    loader = _BoundedLoader(text)
    try:
        try:
            node = loader.get_single_node()
            if node is not None:
                _expanded_size(node)
            data = loader.construct_document(node) if node is not None else None
        except _Refused as exc:
            raise error_cls(f"{source}: refused: {exc}") from None
        except _Invalid as exc:
            where = f"{source}:{exc.line}" if show_line else source
            raise error_cls(f"{where}: {exc}") from None
        except yaml.YAMLError as exc:
            raise error_cls(f"{source}: not valid YAML ({yaml_problem(exc)})") from None
        except RecursionError:
            raise error_cls(f"{source}: refused: lists and mappings nested too deeply") from None
    finally:
        loader.dispose()
    return YamlDocument(data, node)
