"""Small validation toolkit for mission files.

Missions load into frozen dataclasses; every check raises
:class:`~runtime.errors.MissionError` naming the field path, what was expected
and what was found, e.g. ``robots.count: expected an integer >= 1, got -3``.
Unknown keys are errors.
"""

from __future__ import annotations

import contextvars
import functools
import math
import re
import reprlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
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
        self._documented = _DOCUMENTED.get()  # a mission section: its fields are in the registry

    def has(self, key: str) -> bool:
        return key in self.raw

    def path_of(self, key: str | int) -> str:
        return join(self.path, key)

    def get(self, key: str, default: Any = _MISSING) -> Any:
        self._used.add(key)
        if self._documented:
            noted(join(self.path, key), default)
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
            known = sorted(self._used | documented_keys(self.path)) if self._documented else sorted(self._used)
            raise MissionError(
                join(self.path, str(unknown[0])),
                "unknown field" + (f" (known here: {', '.join(known)})" if known else ""),
            )


# ----------------------------------------------------------------------------- the field registry
#
# Every mission field is declared once (runtime/fields.py; the application's own, e.g. robots/fields.py) with
# :func:`document` (``Field(path, type, default, doc, unit)``); docs/missions.md's field
# reference is generated from these declarations (``python -m runtime.docgen``), the
# ``known here`` list of an unknown-field error comes from them, and every field a
# :class:`Section` reads is checked against them (:data:`UNDOCUMENTED`, :data:`BAD_DEFAULTS`,
# tests/runtime/test_docs_schema.py).


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()
"""A field's default when it must be given."""


@dataclass(frozen=True)
class Text:
    """A default the code computes (or that depends on the case), described in words."""

    text: str


@dataclass(frozen=True)
class Field:
    """One documented field.

    ``path`` is the normalised field path: list items are ``[]`` (``network.links[].window``).
    ``default`` is the value the parser uses when the field is absent (checked against the
    parser's own default), :data:`REQUIRED`, or a :class:`Text`. ``when`` names the variant
    the field belongs to (``kind: arc``, ``model: unicycle``); ``""`` for every variant.
    """

    path: str
    type: str
    default: Any
    doc: str
    unit: str = ""
    when: str = ""

    @property
    def parent(self) -> str:
        return parent_of(self.path)

    @property
    def key(self) -> str:
        return self.path[len(self.parent):].lstrip(".") if self.parent else self.path


@dataclass(frozen=True)
class DocSection:
    """A heading of the generated reference: every field under ``path`` not under a deeper section."""

    path: str
    title: str
    intro: str = ""
    order: int = 0


FIELDS: dict[str, list[Field]] = {}
"""Documented fields by normalised path (one per variant), in declaration order."""
DOC_SECTIONS: dict[str, DocSection] = {}
ALIASES: dict[str, str] = {}
"""Section paths read in place of a list item (``formation`` given as one mapping is ``formation[]``)."""
PARSED: set[str] = set()
"""Normalised paths of every field a Section has read in this process."""
UNDOCUMENTED: set[str] = set()
"""Fields a Section read that no :func:`document` declares (tests require it empty)."""
BAD_DEFAULTS: dict[str, str] = {}
"""Fields whose parser default differs from the documented one (tests require it empty)."""

_DOCUMENTED: contextvars.ContextVar[bool] = contextvars.ContextVar("documented", default=False)

_Fn = TypeVar("_Fn", bound=Callable[..., Any])


def mission_parser(fn: _Fn) -> _Fn:
    """Decorate a parser of (part of) a mission: the Sections it reads are checked against the registry.

    Other files read with :class:`Section` (a campaign, a hosts file) are not mission fields.
    """
    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        token = _DOCUMENTED.set(True)
        try:
            return fn(*args, **kwargs)
        finally:
            _DOCUMENTED.reset(token)
    return wrapper  # type: ignore[return-value]


_INDEX = re.compile(r"\[\d+\]")


def normalise(path: str) -> str:
    """``network.links[3].edges[0]`` -> ``network.links[].edges[]``; aliases applied."""
    out = _INDEX.sub("[]", path)
    for src, dst in ALIASES.items():  # only below the aliased path: the field itself keeps its name
        if out.startswith(src + "."):
            return dst + out[len(src):]
    return out


def parent_of(path: str) -> str:
    """``a.b[].c`` -> ``a.b[]``; ``a.b[]`` -> ``a.b``; ``a`` -> ``""``."""
    if path.endswith("[]"):
        return path[:-2]
    cut = path.rfind(".")
    return path[:cut] if cut > 0 else ""


def document(*fields: Field) -> None:
    """Declare fields (one line each, next to their parser)."""
    for f in fields:
        same = FIELDS.setdefault(f.path, [])
        if any(g.when == f.when for g in same):
            raise ValueError(f"field {f.path} ({f.when or 'every variant'}) is documented twice")
        same.append(f)


def doc_section(path: str, title: str, intro: str = "", order: int = 0) -> None:
    """Declare a heading of the generated reference (``order`` sorts the headings)."""
    DOC_SECTIONS[path] = DocSection(path, title, intro, order)


def documented_keys(section_path: str) -> set[str]:
    """Keys documented directly under a section for every variant (for ``known here``)."""
    base = normalise(section_path)
    out = set()
    for path, fs in FIELDS.items():
        if parent_of(path) == base and any(not f.when for f in fs) and not path.endswith("[]"):
            out.add(fs[0].key)
    return out


def noted(path: str, default: Any = _MISSING) -> None:
    """Record that a parser read ``path`` with ``default``; flag it if undocumented or mis-documented."""
    p = normalise(path)
    PARSED.add(p)
    fs = FIELDS.get(p)
    if not fs:
        UNDOCUMENTED.add(p)
        return
    documented = [f.default for f in fs if not isinstance(f.default, Text)]
    if not documented:
        return
    if default is _MISSING:
        if REQUIRED not in documented:
            BAD_DEFAULTS[p] = "required in the code, documented with a default"
    elif not any(d is not REQUIRED and _same(d, default) for d in documented):
        BAD_DEFAULTS[p] = f"code default {default!r}, documented {documented!r}"


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, bool) or isinstance(b, bool) or a is None or b is None:
        return a is b
    if isinstance(a, int | float) and isinstance(b, int | float):
        return a == b
    return type(a) is type(b) and a == b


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
