"""The campaign's override language: dotted paths into a mission mapping, and how an
override's value reads in a case label or a table cell."""

from __future__ import annotations

import copy
import hashlib
import json
import re
from collections.abc import Sequence
from typing import Any

from runtime import schema
from runtime.errors import MissionError

_SAFE = re.compile(r"[^A-Za-z0-9._,=+-]")
_MAX_LABEL = 80

Token = str | int


# -- dotted override paths ----------------------------------------------------------


def parse_path(path: str) -> tuple[Token, ...]:
    """Split ``formation[0].shape.spacing`` into ``("formation", 0, "shape", "spacing")``.

    Raises :class:`MissionError` (path ``path``) when the text is not a dotted path
    of non-empty keys with optional ``[index]`` suffixes (indices >= 0).
    """
    if not isinstance(path, str) or not path:
        raise MissionError(str(path), "an override path must be a non-empty string like 'network.loss'")
    tokens: list[Token] = []
    for part in path.split("."):
        m = re.fullmatch(r"([^\[\]]+)((?:\[[^\[\]]*\])*)", part)
        if m is None:
            raise MissionError(path, f"not a dotted path with [index] suffixes (at {part!r})")
        tokens.append(m.group(1))
        for idx in re.findall(r"\[([^\[\]]*)\]", m.group(2)):
            if not re.fullmatch(r"\d+", idx.strip()):
                raise MissionError(path, f"a list index must be an integer >= 0, got [{idx}]")
            tokens.append(int(idx))
    return tuple(tokens)


def format_path(tokens: Sequence[Token]) -> str:
    """The inverse of :func:`parse_path`, in the field-path style of mission errors."""
    out = ""
    for t in tokens:
        out = schema.join(out, t)
    return out


def set_path(doc: dict[str, Any], path: str, value: Any) -> None:
    """Set ``path`` in ``doc`` to a copy of ``value``, in place.

    Missing (or null) intermediate mappings are created; list indices must exist.
    Raises :class:`MissionError` (path ``path``) when the path cannot be followed.
    """
    tokens = parse_path(path)
    node: Any = doc
    for k, tok in enumerate(tokens):
        last = k == len(tokens) - 1
        where = format_path(tokens[:k]) or "the mission"
        if isinstance(tok, int):
            if not isinstance(node, list):
                raise MissionError(path, f"{where} is {_kind(node)}, not a list: cannot take [{tok}]")
            if tok >= len(node):
                raise MissionError(path, f"index {tok} is out of range: {where} has {len(node)} "
                                         f"item{'s' if len(node) != 1 else ''}")
        else:
            if not isinstance(node, dict):
                raise MissionError(path, f"{where} is {_kind(node)}, not a mapping: cannot set {tok!r}")
            if not last:
                nxt = tokens[k + 1]
                child = node.get(tok)
                if child is None:
                    if isinstance(nxt, int):
                        raise MissionError(path, f"{format_path(tokens[:k + 1])} does not exist: "
                                                 f"no list to take [{nxt}] from")
                    node[tok] = {}
        if last:
            node[tok] = copy.deepcopy(value)
        else:
            node = node[tok]


def get_path(doc: Any, path: str) -> Any:
    """The value at ``path`` in ``doc`` (KeyError/IndexError/TypeError if it is not there)."""
    node = doc
    for tok in parse_path(path):
        node = node[tok]
    return node


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return "a list"
    return f"a {type(value).__name__} ({schema.show(value)})"


# -- labels and cells ---------------------------------------------------------------


def safe_label(text: str) -> str:
    """A filesystem-safe directory name for ``text`` (long texts keep a short hash)."""
    out = _SAFE.sub("_", text).strip(".") or "_"
    if len(out) > _MAX_LABEL:
        digest = hashlib.sha1(text.encode()).hexdigest()[:8]
        out = out[: _MAX_LABEL - 9] + "-" + digest
    return out


def format_value(value: Any) -> str:
    """A short text for an override value in a label or a table cell."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        short = format(value, "g")
        return short if float(short) == value else repr(value)
    if isinstance(value, int | str):
        return str(value)
    return json.dumps(value, separators=(",", ":"), sort_keys=True, default=str)


def short_names(keys: Sequence[str]) -> dict[str, str]:
    """Label names for grid keys: the path without its first part (``network.loss`` -> ``loss``).

    Falls back to the full paths when the short names would collide.
    """
    def short(k: str) -> str:
        tokens = parse_path(k)
        rest = list(tokens[1:])
        while rest and isinstance(rest[0], int):
            rest.pop(0)
        return _label_path(rest) if rest else _label_path(tokens)

    names = {k: short(k) for k in keys}
    if len(set(names.values())) < len(names):
        return {k: _label_path(parse_path(k)) for k in keys}
    return names


def _label_path(tokens: Sequence[Token]) -> str:
    """A dotted path as it reads in a directory name: list indices join their list's name
    (``links[0].burst.p_gb`` -> ``links0.burst.p_gb``), since brackets are not kept there."""
    out = ""
    for t in tokens:
        out = f"{out}{t}" if isinstance(t, int) and out else (f"{out}.{t}" if out else str(t))
    return out


def grid_label(items: Sequence[tuple[str, Any]], keys: Sequence[str]) -> str:
    names = short_names(keys)
    return ",".join(f"{names[k]}={format_value(v)}" for k, v in items)
