"""Pydantic's validation errors of a scenario, said in the words of its TOML file.

Pydantic locates an error by its own path (`faults.0.kill.robots.0`: the union's tag
is part of it, so is every vertex of a polygon) and words it for Python
(`Input should be a valid tuple`). This module walks the scenario model along that
path to say instead which key it is as written in TOML (`faults[0].robots`), what
the key must be (`a list of integers >= 0`, `one of circle, star, polyline`) and, for
an unknown key, which one was meant. Errors inside one element (a polygon, a point,
a list of slots) become one message about the element.
"""

from __future__ import annotations

import difflib
import types
import typing
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from fluidswarm.common.tomlkeys import KeyPath, key_text, split_key_text

MAX_SHOWN = 60
"""Characters of a value quoted in a message before it is cut."""
NEAR = 0.65
"""difflib similarity from which an unknown name is taken for a near miss ("los" and
"loss" are 0.86; "square" and "star", 0.6, are not)."""
_NAME_PATTERN = r"^[A-Za-z0-9_\-]+$"
_TYPE_WORDS = {
    "float_type": "a number",
    "float_parsing": "a number",
    "int_type": "an integer",
    "int_parsing": "an integer",
    "int_from_float": "an integer",
    "bool_type": "true or false",
    "bool_parsing": "true or false",
    "string_type": "a string",
    "finite_number": "a finite number",
    "model_type": "a table",
    "model_attributes_type": "a table",
    "dict_type": "a table",
}
_BOUND_WORDS = {
    "greater_than": ("gt", "greater than"),
    "greater_than_equal": ("ge", "greater than or equal to"),
    "less_than": ("lt", "less than"),
    "less_than_equal": ("le", "less than or equal to"),
}
_SHAPE_ERRORS = {"list_type", "tuple_type", "too_short", "too_long"}


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a scenario: the key (as in TOML) and a sentence about it."""

    path: KeyPath
    text: str


def problems(errors: Sequence[dict[str, Any]], root: type, data: Any) -> list[Problem]:
    """The errors of `root.model_validate(data)` (pydantic's `ValidationError.errors()`)
    as problems, one per element and message, in pydantic's order."""
    out: list[Problem] = []
    for error in errors:
        problem = _problem(error, root, data)
        if problem not in out:
            out.append(problem)
    return out


# ---------------------------------------------------------------- the model's shape


@dataclass(frozen=True)
class _Node:
    """What the model expects at a key: the type (Annotated and None taken off), its
    constraints (gt, min_length, ...) and, for a tagged union, the tag's key."""

    ann: Any
    bounds: tuple[tuple[str, Any], ...] = ()
    discriminator: str | None = None

    def bound(self, name: str) -> Any:
        return next((v for k, v in self.bounds if k == name), None)

    @property
    def model(self) -> type | None:
        fields = getattr(self.ann, "model_fields", None)
        return self.ann if isinstance(self.ann, type) and fields is not None else None

    @property
    def members(self) -> dict[str, type]:
        """A tagged union's models by tag value (empty for anything else)."""
        if self.discriminator is None or not _is_union(self.ann):
            return {}
        return {
            str(typing.get_args(m.model_fields[self.discriminator].annotation)[0]): m
            for m in typing.get_args(self.ann)
        }

    def items(self, index: int) -> _Node | None:
        origin, args = typing.get_origin(self.ann), typing.get_args(self.ann)
        if origin is list and args:
            return _node(args[0])
        if origin is tuple and args:
            return _node(args[index]) if index < len(args) and args[-1] is not ... else None
        return None

    @property
    def container(self) -> bool:
        """Whether a key below this one is an element of its own (a table, a fault, an
        obstacle) rather than part of this value (a vertex of a polygon)."""
        if self.model is not None or self.members:
            return True
        if typing.get_origin(self.ann) is list:
            item = self.items(0)
            return item is not None and (item.container or typing.get_origin(item.ann) is list)
        return False


def _node(ann: Any, metadata: Sequence[Any] = (), discriminator: str | None = None) -> _Node:
    bounds: list[tuple[str, Any]] = []
    pending = list(metadata)
    while True:
        if typing.get_origin(ann) is typing.Annotated:
            ann, *extra = typing.get_args(ann)
            pending.extend(extra)
            continue
        if _is_union(ann) and type(None) in typing.get_args(ann):
            rest = [a for a in typing.get_args(ann) if a is not type(None)]
            ann = rest[0] if len(rest) == 1 else typing.Union[tuple(rest)]  # noqa: UP007
            continue
        break
    while pending:
        meta = pending.pop(0)
        if hasattr(meta, "discriminator") and hasattr(meta, "metadata"):  # a FieldInfo
            discriminator = discriminator or meta.discriminator
            pending.extend(meta.metadata)
            continue
        for name in ("gt", "ge", "lt", "le", "min_length", "max_length"):
            if getattr(meta, name, None) is not None:
                bounds.append((name, getattr(meta, name)))
    return _Node(ann, tuple(bounds), discriminator)


def _is_union(ann: Any) -> bool:
    return typing.get_origin(ann) in (typing.Union, types.UnionType)


@dataclass(frozen=True)
class _Step:
    """One part of pydantic's error location: the key part (None for a union's tag),
    the tag's model name if it is one, and what the model expects there (None when the
    key is unknown to the model)."""

    part: str | int | None
    node: _Node | None
    tag: str | None = None


def _walk(root: type, loc: Sequence[str | int]) -> list[_Step]:
    steps: list[_Step] = []
    node: _Node | None = _Node(root)
    for part in loc:
        nxt: _Node | None = None
        tag = None
        if node is not None and node.members and isinstance(part, str):
            member = node.members.get(part)
            nxt, tag = (_Node(member) if member else None), part
            steps.append(_Step(None, nxt, tag))
            node = nxt
            continue
        if node is not None and node.model is not None and isinstance(part, str):
            field = node.model.model_fields.get(part)
            if field is not None:
                nxt = _node(field.annotation, field.metadata, field.discriminator)
        elif node is not None and isinstance(part, int):
            nxt = node.items(part)
        steps.append(_Step(part, nxt))
        node = nxt
    return steps


def _parts(steps: Sequence[_Step]) -> KeyPath:
    return tuple(s.part for s in steps if s.part is not None)


def _element(steps: list[_Step]) -> int:
    """How many steps make the element an error belongs to: down to the first key whose
    value is not a container (a polygon is one element, its vertices are not)."""
    for i, step in enumerate(steps):
        if step.part is not None and (step.node is None or not step.node.container):
            return i + 1
    return len(steps)


# ------------------------------------------------------------------------ the words


def _problem(error: dict[str, Any], root: type, data: Any) -> Problem:
    loc = tuple(error.get("loc", ()))
    kind = error["type"]
    steps = _walk(root, loc)
    cut = _element(steps)
    element, inner = steps[:cut], steps[cut:]
    path = _parts(element)
    key = key_text(path)
    node = element[-1].node if element else _Node(root)
    value = error.get("input")
    # An error inside the element's value (a vertex, a slot, a missing tuple item) is
    # said about the whole value: all such errors of one element give one message.
    if _parts(inner):
        return Problem(path, f"{key} must be {_describe(node)}, got {shown(_lookup(data, path))}")
    if kind == "extra_forbidden":
        return Problem(path, _unknown_key(element, root))
    if kind == "missing":
        return Problem(path, f"required key {key} is missing")
    if kind in ("union_tag_invalid", "union_tag_not_found") and node is not None:
        tags = list(node.members)
        tag_key = key_text((*path, node.discriminator or "kind"))
        tag_path = (*path, node.discriminator or "kind")
        if not isinstance(value, dict):
            return Problem(path, f"{key} must be a table, got {shown(value)}")
        if kind == "union_tag_not_found" or node.discriminator not in value:
            return Problem(tag_path, f"required key {tag_key} is missing: one of {', '.join(tags)}")
        got = value[node.discriminator]
        return Problem(tag_path, _one_of(tag_key, tags, got))
    if kind == "literal_error" and node is not None:
        return Problem(path, _one_of(key, [str(c) for c in typing.get_args(node.ann)], value))
    if kind in _BOUND_WORDS:
        name, words = _BOUND_WORDS[kind]
        bound = error.get("ctx", {}).get(name)
        return Problem(path, f"{key} must be {words} {_number(bound)}, got {shown(value)}")
    if kind in _TYPE_WORDS:
        return Problem(path, f"{key} must be {_TYPE_WORDS[kind]}, got {shown(value)}")
    if kind in _SHAPE_ERRORS and node is not None:
        return Problem(path, f"{key} must be {_describe(node)}, got {shown(value)}")
    if kind == "string_too_short":
        least = error.get("ctx", {}).get("min_length", 1)
        words = "must not be empty" if least == 1 else f"must have at least {least} characters"
        return Problem(path, f"{key} {words}")
    if kind == "string_pattern_mismatch":
        pattern = error.get("ctx", {}).get("pattern")
        words = (
            "only letters, digits, '_' and '-'"
            if pattern == _NAME_PATTERN
            else f"text matching {pattern}"
        )
        return Problem(path, f"{key} must be {words}, got {shown(value)}")
    if kind in ("value_error", "assertion_error"):
        return _validator_problem(error, node, path)
    return Problem(path, f"{key}: {error.get('msg', kind)}" if key else error.get("msg", kind))


def _validator_problem(error: dict[str, Any], node: _Node | None, path: KeyPath) -> Problem:
    """A model validator's message. It starts with the key it is about, relative to its
    table ("inner_radius must be ...", "faults[0].robots: ..."), which becomes the full
    key; one that starts with no key of the table is said about the table."""
    exc = error.get("ctx", {}).get("error")
    text = str(exc) if exc is not None else str(error.get("msg", ""))
    split = split_key_text(text)
    if split is not None and node is not None:
        relative, rest = split
        if node.model is not None and relative and relative[0] in node.model.model_fields:
            full = (*path, *relative)
            return Problem(full, key_text(full) + rest)
    return Problem(path, f"{key_text(path)}: {text}" if path else text)


def _unknown_key(element: list[_Step], root: type) -> str:
    path = _parts(element)
    name = path[-1]
    parent = element[:-1]
    owner = parent[-1].node if parent else _Node(root)
    allowed = list(owner.model.model_fields) if owner and owner.model else []
    text = f"unknown key {key_text(path)}"
    near = difflib.get_close_matches(str(name), allowed, n=1, cutoff=NEAR)
    if near:
        return f"{text} (did you mean {key_text((*path[:-1], near[0]))}?)"
    if not allowed:
        return text
    table = key_text(path[:-1])
    where = f"[{table}]" if table else "the top level"
    tag = parent[-1].tag if parent else None
    if tag is not None:
        where += f' with kind = "{tag}"'
    return f"{text}: {where} takes {', '.join(allowed)}"


def _one_of(key: str, choices: list[str], got: Any) -> str:
    text = f"{key} must be one of {', '.join(choices)}, got {shown(got)}"
    near = difflib.get_close_matches(got, choices, n=1, cutoff=NEAR) if isinstance(got, str) else []
    return f"{text} (did you mean {near[0]}?)" if near else text


def _describe(node: _Node | None) -> str:
    """What a value must be, in TOML words: "a list of at least 3 points [x, y]"."""
    if node is None:
        return "a valid value"
    ann = node.ann
    if node.members:
        return f"a table with kind = one of {', '.join(node.members)}"
    if node.model is not None:
        return "a table"
    origin, args = typing.get_origin(ann), typing.get_args(ann)
    if origin is typing.Literal:
        return "one of " + ", ".join(str(a) for a in args)
    if origin is tuple:
        items = [_node(a) for a in args]
        if len(items) == 2 and all(i.ann is float for i in items):
            return "a point [x, y] of finite numbers"
        if len(items) == 2 and all(_is_point(i) for i in items):
            return "two points [[x0, y0], [x1, y1]]"
        return f"a list of {len(items)} values"
    if origin is list:
        item = node.items(0)
        least = node.bound("min_length")
        return f"a list of {f'at least {least} ' if least else ''}{_plural(item)}"
    words = {float: "a number", int: "an integer", bool: "true or false", str: "a string"}
    return words.get(ann, "a valid value") + _bounds(node)


def _plural(node: _Node | None) -> str:
    if node is None:
        return "values"
    if _is_point(node):
        return "points [x, y]"
    if typing.get_origin(node.ann) is list and _is_point(node.items(0)):
        return "polygons [[x, y], ...]"
    if node.model is not None or node.members:
        return "tables"
    words = {float: "numbers", int: "integers", bool: "booleans", str: "strings"}
    return words.get(node.ann, "values") + _bounds(node)


def _is_point(node: _Node | None) -> bool:
    if node is None or typing.get_origin(node.ann) is not tuple:
        return False
    args = typing.get_args(node.ann)
    return len(args) == 2 and all(_node(a).ann is float for a in args)


def _bounds(node: _Node) -> str:
    signs = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}
    return "".join(f" {signs[k]} {_number(v)}" for k, v in node.bounds if k in signs)


def _number(value: Any) -> str:
    return f"{value:g}" if isinstance(value, int | float) else str(value)


def _lookup(data: Any, path: KeyPath) -> Any:
    for part in path:
        try:
            data = data[part]
        except (KeyError, IndexError, TypeError):
            return None
    return data


def shown(value: Any) -> str:
    """A value as a message quotes it (TOML-like, cut to MAX_SHOWN characters)."""
    text = _shown(value)
    return text if len(text) <= MAX_SHOWN else text[: MAX_SHOWN - 3] + "..."


def _shown(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str | int | float):
        return repr(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_shown(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{key_text((k,))} = {_shown(v)}" for k, v in value.items()) + "}"
    return repr(value)
