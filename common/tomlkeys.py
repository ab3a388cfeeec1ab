"""Keys of a TOML document as the user wrote them: their text (`faults[1].robots`) and
the line that defines them.

tomllib returns values without positions, so the lines come from a light scan of the
source: table headers, array-of-tables headers, `key = value` lines and the elements
of array values. The scan knows strings, comments and brackets (so a line inside a
multi-line array or string is never taken for a key) and records only what it sees
written; `line_of` falls back to the nearest enclosing key that is written, and gives
no line at all rather than a guessed one.
"""

from __future__ import annotations

import json
import re
import tomllib
from collections.abc import Sequence

KeyPath = tuple[str | int, ...]
"""A key: table and key names, and list indices, e.g. ("faults", 1, "robots")."""

_BARE = re.compile(r"[A-Za-z0-9_-]+")
_KEY_TEXT = re.compile(r"[A-Za-z0-9_-]+(?:\[\d+\])*(?:\.[A-Za-z0-9_-]+(?:\[\d+\])*)*")
_INDEX = re.compile(r"\[(\d+)\]")


def key_text(path: Sequence[str | int]) -> str:
    """("faults", 1, "robots") -> "faults[1].robots"; a name that is no bare TOML key is
    quoted ("a b" -> '"a b"')."""
    out = ""
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            name = part if _BARE.fullmatch(part) else json.dumps(part)
            out += f".{name}" if out else name
    return out


def split_key_text(text: str) -> tuple[KeyPath, str] | None:
    """The key a message starts with and the rest: "faults[0].robots: slot 9" ->
    (("faults", 0, "robots"), ": slot 9"); None if it starts with no key followed by
    a colon, a space or its end."""
    m = _KEY_TEXT.match(text)
    if m is None or (m.end() < len(text) and text[m.end()] not in ": "):
        return None
    path: list[str | int] = []
    for dotted in m.group().split("."):
        name, _, indices = dotted.partition("[")
        path.append(name)
        path.extend(int(i) for i in _INDEX.findall("[" + indices) if indices)
    return tuple(path), text[m.end() :]


def line_of(lines: dict[KeyPath, int], path: Sequence[str | int]) -> int | None:
    """The line of `path`, else of the nearest enclosing key written in the file."""
    for end in range(len(path), 0, -1):
        line = lines.get(tuple(path[:end]))
        if line is not None:
            return line
    return None


def key_lines(source: str) -> dict[KeyPath, int]:
    """The 1-based line of every key the source defines explicitly, and of the elements
    of its array values. Meant for valid TOML (tomllib has read it); on anything it
    does not understand it records nothing for that line."""
    scan = _Scan()
    for number, line in enumerate(source.splitlines(), start=1):
        scan.line(line, number)
    return scan.found


class _Scan:
    """The scanner's state between lines: the current table, the array-of-tables
    indices, and an unfinished value (open brackets, a multi-line string)."""

    def __init__(self) -> None:
        self.found: dict[KeyPath, int] = {}
        self.table: KeyPath = ()
        self.arrays: dict[KeyPath, int] = {}  # array-of-tables path -> current index
        self.value: _Value | None = None

    def line(self, text: str, number: int) -> None:
        if self.value is not None:
            self._continue(text, 0, number)
            return
        stripped = text.lstrip()
        if not stripped or stripped.startswith("#"):
            return
        if stripped.startswith("["):
            self._header(stripped, number)
            return
        parsed = _dotted_key(text)
        if parsed is None:
            return
        parts, rest = parsed
        if not rest.startswith("="):
            return
        path = self.table + parts
        self.found.setdefault(path, number)
        self.value = _Value(path)
        self._continue(text, len(text) - len(rest) + 1, number)

    def _header(self, text: str, number: int) -> None:
        double = text.startswith("[[")
        parsed = _dotted_key(text[2:] if double else text[1:])
        if parsed is None:
            self.table = ("?",)  # not understood: record nothing until the next header
            return
        parts, rest = parsed
        if not rest.startswith("]]" if double else "]"):
            self.table = ("?",)
            return
        path = self._resolve(parts)
        if double:
            index = self.arrays.get(path, -1) + 1
            self.arrays[path] = index
            self.found.setdefault(path, number)
            path = (*path, index)
        self.found.setdefault(path, number)
        self.table = path

    def _resolve(self, parts: KeyPath) -> KeyPath:
        """A header's path with the current index of every array of tables above its
        last part ([faults.x] after the second [[faults]] is faults[1].x)."""
        out: list[str | int] = []
        for part in parts[:-1]:
            out.append(part)
            if tuple(out) in self.arrays:
                out.append(self.arrays[tuple(out)])
        return (*out, parts[-1])

    def _continue(self, text: str, start: int, number: int) -> None:
        value = self.value
        assert value is not None
        if value.scan(text, start, number, self.found):
            self.value = None


class _Value:
    """One value being scanned, possibly over several lines; records the line of each
    element of an array value (its first character)."""

    def __init__(self, path: KeyPath) -> None:
        self.path = path
        self.stack: list[str] = []  # open brackets: "[" or "{"
        self.string: str | None = None  # an open multi-line string's delimiter
        self.element = 0  # index of the next element of the outermost array
        self.expecting = False  # inside the outermost array, before an element

    def scan(self, text: str, i: int, number: int, found: dict[KeyPath, int]) -> bool:
        """Scan `text` from `i`; True once the value is complete."""
        n = len(text)
        while i < n:
            if self.string is not None:
                end = _string_end(text, i, self.string)
                if end < 0:
                    return False
                self.string, i = None, end
                continue
            ch = text[i]
            if ch in " \t\r":
                i += 1
                continue
            if ch == "#":
                break
            if self.expecting and ch not in ",]":
                found.setdefault((*self.path, self.element), number)
                self.expecting = False
            if ch in "\"'":
                delim = ch * 3 if text.startswith(ch * 3, i) else ch
                end = _string_end(text, i + len(delim), delim)
                if end < 0:
                    if len(delim) == 1:
                        return True  # a one-line string cannot go on: not understood
                    self.string = delim
                    return False
                i = end
                continue
            if ch in "[{":
                self.stack.append(ch)
                if self.stack == ["["]:
                    self.expecting = True
            elif ch in "]}":
                if self.stack:
                    self.stack.pop()
                self.expecting = False
            elif ch == "," and self.stack == ["["]:
                self.element += 1
                self.expecting = True
            i += 1
        return not self.stack


def _string_end(text: str, i: int, delim: str) -> int:
    """The index just after the closing `delim` of a string whose content starts at
    `i`, or -1 if it does not close on this line. Basic strings have escapes."""
    escapes = delim[0] == '"'
    while i < len(text):
        if escapes and text[i] == "\\":
            i += 2
            continue
        if text.startswith(delim, i):
            end = i + len(delim)
            while end < len(text) and text[end] == delim[0] and len(delim) == 3:
                end += 1  # up to two quotes may end a multi-line string's content
            return end
        i += 1
    return -1


def _dotted_key(text: str) -> tuple[KeyPath, str] | None:
    """A (dotted) key at the start of `text`: its parts and the text after it (leading
    blanks removed); None if there is none."""
    parts: list[str | int] = []
    i = 0
    while True:
        while i < len(text) and text[i] in " \t":
            i += 1
        if i < len(text) and text[i] in "\"'":
            quote = text[i]
            end = text.find(quote, i + 1)
            while quote == '"' and end > 0 and _escaped(text, end):
                end = text.find(quote, end + 1)
            if end < 0:
                return None
            try:
                parts.append(tomllib.loads(f"k = {text[i : end + 1]}")["k"])
            except tomllib.TOMLDecodeError:
                return None
            i = end + 1
        else:
            m = _BARE.match(text, i)
            if m is None:
                return None
            parts.append(m.group())
            i = m.end()
        while i < len(text) and text[i] in " \t":
            i += 1
        if i < len(text) and text[i] == ".":
            i += 1
            continue
        return tuple(parts), text[i:]


def _escaped(text: str, i: int) -> bool:
    """Whether the character at i follows an odd number of backslashes."""
    count = 0
    while i - count - 1 >= 0 and text[i - count - 1] == "\\":
        count += 1
    return count % 2 == 1
