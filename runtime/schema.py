"""Small validation toolkit for mission files.

Missions load into frozen dataclasses; every check raises
:class:`~runtime.errors.MissionError` naming the field path, what was expected
and what was found, e.g. ``robots.count: expected an integer >= 1, got -3``.
Unknown keys are errors.
"""

from __future__ import annotations

import math
import re
import reprlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, TypeVar

from runtime.errors import MissionError

T = TypeVar("T")

_MISSING = object()

NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
"""Names that become a path segment or a Zenoh key chunk (a mission's ``name``, a fleet id):
1-64 letters, digits, '.', '_' or '-', starting with a letter or digit."""
NAME_RULE = "a name of letters, digits, '.', '_' or '-' that starts with a letter or digit, at most 64 characters"


def join(path: str, key: str | int) -> str:
    """Extend a field path with a key (``a.b``) or an index (``a[3]``)."""
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


_REPR = reprlib.Repr()
_REPR.maxlevel = 3
_REPR.maxlist = _REPR.maxtuple = _REPR.maxset = _REPR.maxfrozenset = _REPR.maxdeque = 6
_REPR.maxdict = 4
_REPR.maxstring = _REPR.maxother = 60
_REPR.maxlong = 40


def show(value: Any) -> str:
    """Short representation of a value for an error message.

    Bounded: at most a few items of a list or mapping and a few levels are rendered
    (a value can be huge, e.g. the shared lists of YAML aliases), then cut to 60 characters.
    """
    try:
        text = _REPR.repr(value)
    except Exception:  # e.g. an integer too long to print
        text = f"<{type(value).__name__}>"
    return text if len(text) <= 60 else text[:57] + "..."


def fail(path: str, expected: str, got: Any = _MISSING) -> MissionError:
    if got is _MISSING:
        return MissionError(path, expected)
    return MissionError(path, f"expected {expected}, got {show(got)}")


class Section:
    """A mapping being read; remembers which keys were consumed.

    Call :meth:`done` at the end to reject unknown keys.
    """

    def __init__(self, raw: Any, path: str) -> None:
        if raw is None:
            raw = {}
        if not isinstance(raw, Mapping):
            raise fail(path or "mission", "a mapping", raw)
        self.raw = raw
        self.path = path
        self._used: set[str] = set()

    def has(self, key: str) -> bool:
        return key in self.raw

    def path_of(self, key: str | int) -> str:
        return join(self.path, key)

    def get(self, key: str, default: Any = _MISSING) -> Any:
        self._used.add(key)
        if key in self.raw:
            return self.raw[key]
        if default is _MISSING:
            raise MissionError(join(self.path, key), "required field is missing")
        return default

    def section(self, key: str, default: Any = _MISSING) -> Section:
        return Section(self.get(key, default), join(self.path, key))

    def number(self, key: str, default: Any = _MISSING, *, lo: float | None = None,
               hi: float | None = None, lo_open: bool = False) -> float:
        return number(self.get(key, default), join(self.path, key), lo=lo, hi=hi, lo_open=lo_open)

    def integer(self, key: str, default: Any = _MISSING, *, lo: int | None = None,
                hi: int | None = None) -> int:
        return integer(self.get(key, default), join(self.path, key), lo=lo, hi=hi)

    def boolean(self, key: str, default: Any = _MISSING) -> bool:
        value = self.get(key, default)
        if not isinstance(value, bool):
            raise fail(join(self.path, key), "true or false", value)
        return value

    def string(self, key: str, default: Any = _MISSING) -> str:
        value = self.get(key, default)
        if not isinstance(value, str) or not value:
            raise fail(join(self.path, key), "a non-empty string", value)
        return value

    def choice(self, key: str, options: Sequence[str], default: Any = _MISSING) -> str:
        value = self.get(key, default)
        if value not in options:
            raise fail(join(self.path, key), "one of " + " | ".join(options), value)
        return value

    def done(self) -> None:
        unknown = [k for k in self.raw if k not in self._used]
        if unknown:
            known = sorted(self._used)
            raise MissionError(
                join(self.path, str(unknown[0])),
                "unknown field" + (f" (known here: {', '.join(known)})" if known else ""),
            )


def safe_name(value: Any, path: str) -> str:
    """A :data:`NAME_PATTERN` name, or MissionError naming ``path``."""
    if not isinstance(value, str) or NAME_PATTERN.fullmatch(value) is None:
        raise fail(path, NAME_RULE, value)
    return value


def number(value: Any, path: str, *, lo: float | None = None, hi: float | None = None,
           lo_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise fail(path, "a finite number", value)
    value = float(value)
    if lo is not None and (value < lo or (lo_open and value == lo)):
        bound = f"> {lo:g}" if lo_open else f">= {lo:g}"
        raise fail(path, f"a number {bound}", value)
    if hi is not None and value > hi:
        raise fail(path, f"a number <= {hi:g}", value)
    return value


def integer(value: Any, path: str, *, lo: int | None = None, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise fail(path, "an integer", value)
    if lo is not None and value < lo:
        raise fail(path, f"an integer >= {lo}", value)
    if hi is not None and value > hi:
        raise fail(path, f"an integer <= {hi}", value)
    return value


def sequence(value: Any, path: str, *, min_len: int = 0, max_len: int | None = None) -> list[Any]:
    if isinstance(value, str | bytes) or not isinstance(value, Sequence):
        raise fail(path, "a list", value)
    if len(value) < min_len:
        raise fail(path, f"a list of at least {min_len} items", value)
    if max_len is not None and len(value) > max_len:
        raise fail(path, f"a list of at most {max_len} items", value)
    return list(value)


def vector(value: Any, path: str, dims: int) -> tuple[float, ...]:
    items = sequence(value, path)
    if len(items) != dims:
        raise fail(path, f"a list of {dims} numbers", value)
    return tuple(number(v, join(path, k)) for k, v in enumerate(items))


def each(value: Any, path: str, parse: Callable[[Any, str], T], *, min_len: int = 0) -> list[T]:
    return [parse(item, join(path, k)) for k, item in enumerate(sequence(value, path, min_len=min_len))]


def increasing(times: Iterable[float], path: str, key: str = "at") -> None:
    last = -math.inf
    for k, t in enumerate(times):
        if t <= last:
            raise MissionError(join(join(path, k), key), f"times must increase (got {t:g} after {last:g})")
        last = t
