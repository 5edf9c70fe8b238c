"""Generate the field tables of docs/missions.md (and docs/plants.md) from the documented fields.

    python -m runtime.docgen [--check] [--app NAME] [DOC ...]   (default: docs/missions.md docs/plants.md)

Every field is declared once with :func:`runtime.schema.document` (runtime/fields.py, and the
application's own, robots/fields.py for the formation app). The document holds one block per
:func:`runtime.schema.doc_section`::

    <!-- fields: network -->
    ... (generated: do not edit) ...
    <!-- end fields -->

and this command rewrites what is between the markers; the prose around them is kept.
The reference, the document with the top-level block (``<!-- fields: top -->``), must hold
a block for every section; another document (docs/plants.md: ``plant``) holds the blocks
it names, at least one.
``--check`` rewrites nothing and exits 1 when a file differs from what it would write.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Any

from runtime import fields as _fields  # noqa: F401  (the runtime's documented fields)
from runtime import schema
from runtime.app import load_app
from runtime.errors import FleetError

DEFAULT_DOC = Path(__file__).resolve().parent.parent / "docs" / "missions.md"
DEFAULT_DOCS = (DEFAULT_DOC, DEFAULT_DOC.parent / "plants.md")
TOP = "top"
"""The marker name of the top-level section (path ``""``)."""


def _begin(path: str) -> str:
    return f"<!-- fields: {path or TOP} -->"


END = "<!-- end fields -->"
_BLOCK = re.compile(r"<!-- fields: (?P<path>[^ ]*) -->\n(?P<body>.*?)<!-- end fields -->", re.S)


def section_of(path: str) -> str:
    """The declared section a field's table is in: the longest one above it."""
    best = ""
    for sec in schema.DOC_SECTIONS:
        if sec and (path.startswith(sec + ".") or path.startswith(sec + "[")) and len(sec) > len(best):
            best = sec
    return best


def relative(path: str, section: str) -> str:
    return path[len(section):].lstrip(".") if section else path


def show_default(value: Any) -> str:
    if value is schema.REQUIRED:
        return "required"
    if isinstance(value, schema.Text):
        return value.text
    return f"`{_yaml(value)}`"


def _yaml(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_yaml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_yaml(v)}" for k, v in value.items()) + "}"
    return str(value)


_PIPE = re.compile(r"(?<!\\)\|")


def _cell(text: str) -> str:
    """A table cell: a '|' (even inside backticks) must be escaped."""
    return _PIPE.sub(r"\\|", text.replace("\n", " "))


def _table(fields: list[schema.Field], section: str) -> list[str]:
    out = ["| field | type | default | unit | meaning |", "|---|---|---|---|---|"]
    for f in fields:
        cells = (f"`{relative(f.path, section)}`", f.type, show_default(f.default), f.unit, f.doc)
        out.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return out


def render_section(section: str) -> str:
    """The generated block of one section: its intro, the fields of every variant, then each variant's."""
    sec = schema.DOC_SECTIONS[section]
    fields = [f for fs in schema.FIELDS.values() for f in fs if section_of(f.path) == section]
    lines: list[str] = []
    if sec.intro:
        lines += [sec.intro, ""]
    common = [f for f in fields if not f.when]
    if common:
        lines += _table(common, section)
    variants = list(dict.fromkeys(f.when for f in fields if f.when))
    for when in variants:
        if lines:
            lines.append("")
        lines += [f"With `{when}`:" if ":" in when else f"As {when}:", ""]
        lines += _table([f for f in fields if f.when == when], section)
    return "\n".join(lines) + "\n"


def generate(text: str) -> str:
    """``text`` with every generated block rewritten; FleetError if a block names no section, a
    section has two blocks, or (in the reference, the document with the top-level block) a
    section has none; a document with no block at all is refused too."""
    seen: list[str] = []

    def repl(m: re.Match[str]) -> str:
        path = "" if m.group("path") == TOP else m.group("path")
        if path not in schema.DOC_SECTIONS:
            raise FleetError(f"a block names no documented section: {_begin(path)}")
        seen.append(path)
        return f"{_begin(path)}\n{render_section(path)}{END}"

    out = _BLOCK.sub(repl, text)
    if not seen:
        raise FleetError(f"no generated block ({_begin('<section>')} ... {END}) in the document")
    missing = [p for p in sorted(schema.DOC_SECTIONS, key=lambda p: schema.DOC_SECTIONS[p].order) if p not in seen]
    if missing and "" in seen:
        raise FleetError("no block for section(s) " + ", ".join(_begin(p) for p in missing))
    twice = sorted({p for p in seen if seen.count(p) > 1})
    if twice:
        raise FleetError("section(s) with more than one block: " + ", ".join(twice))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m runtime.docgen", description=__doc__.splitlines()[0])
    ap.add_argument("docs", nargs="*", default=[str(d) for d in DEFAULT_DOCS],
                    help="the documents (default: docs/missions.md docs/plants.md)")
    ap.add_argument("--check", action="store_true", help="exit 1 if a document is not up to date")
    ap.add_argument("--app", default=None, help="the application whose fields to document (default: formation)")
    args = ap.parse_args(argv)
    texts: list[tuple[Path, str, str]] = []
    try:
        load_app(args.app)  # registers the application's fields
        for doc in args.docs:
            path = Path(doc)
            text = path.read_text(encoding="utf-8")
            try:
                texts.append((path, text, generate(text)))
            except FleetError as exc:
                raise FleetError(f"{path}: {exc}") from None
    except (FleetError, OSError) as exc:
        print(f"docgen: error: {exc}", file=sys.stderr)
        return 2
    if args.check:
        stale = [path for path, text, new in texts if new != text]
        for path in stale:
            print(f"docgen: {path} is out of date: run python -m runtime.docgen", file=sys.stderr)
        if stale:
            return 1
        for path, _, _ in texts:
            print(f"docgen: {path} is up to date")
        return 0
    for path, text, new in texts:
        if new != text:
            path.write_text(new, encoding="utf-8")
            print(f"docgen: wrote {path}")
        else:
            print(f"docgen: {path} unchanged")
    return 0


if __name__ == "__main__":
    sys.exit(main())
