"""The campaign file: its dataclasses and :func:`load_campaign`, which reads and checks it
(not yet the missions it generates; see :mod:`runtime.campaign.expand`)."""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from runtime import missionfile, schema
from runtime.campaign.overrides import grid_label, parse_path, safe_label
from runtime.errors import MissionError

LINKS_FAULTED, LINKS_ALL = "faulted", "all"
MODES = ("sim", "run")
SEED_KEY = "seed"
CASE_AXIS = "case"
"""``sweep: case`` puts the explicit cases on the x axis."""

_NAME = re.compile(r"^[A-Za-z0-9._-]+$")


@dataclass(frozen=True)
class Override:
    """One value set in a generated mission, and the campaign field it came from."""

    field: str
    """Campaign field that set it, e.g. ``grid.network.loss[2]`` or ``cases[1].set.faults``."""
    path: str
    """Dotted path into the mission, e.g. ``network.loss``."""
    value: Any


@dataclass(frozen=True)
class CaseSpec:
    """An explicit entry of ``cases:``."""

    label: str
    overrides: tuple[Override, ...]


@dataclass(frozen=True)
class Campaign:
    name: str
    source: Path
    base: Path
    base_raw: dict[str, Any] = field(repr=False)
    mode: str = "sim"
    speed: float = 1.0
    common: tuple[Override, ...] = ()
    grid: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    cases: tuple[CaseSpec, ...] = ()
    sweep: str | None = None
    """A grid key, ``"case"``, or None when there is nothing to sweep."""
    references: tuple[CaseSpec, ...] = ()
    """Named overrides applied on top of each case's mission: its paired references."""
    margin: float | None = None
    """Passed to the application's ``compare_runs`` (None: the application's default)."""
    links: str | tuple[str, ...] = LINKS_FAULTED
    """The links whose loss the table reports: ``faulted``, ``all`` or link names ``"j->i"``."""
    metrics: Any = None
    """The application's part of ``metrics:`` (from its ``parse_campaign_metrics``), None if none."""

    @property
    def grid_keys(self) -> tuple[str, ...]:
        return tuple(k for k, _ in self.grid)


@dataclass(frozen=True)
class Case:
    index: int
    label: str
    """Directory name of the case: filesystem-safe and unique in the campaign."""
    case: str | None
    """Label of the explicit case it comes from, None for a pure grid point."""
    values: dict[str, Any]
    """Grid key -> value for this case."""
    overrides: tuple[Override, ...]


def load_campaign(path: str | Path) -> Campaign:
    """Read and check a campaign file (not yet the missions it generates)."""
    p = Path(path)
    raw = missionfile.read_yaml(p)
    root = schema.Section(raw, "")
    name = root.string("name", p.stem)
    if not _NAME.match(name):
        raise schema.fail("name", "a name of letters, digits, '.', '_' or '-'", name)
    base_text = root.string("base")
    base = (p.parent / base_text).resolve() if not Path(base_text).is_absolute() else Path(base_text)
    try:
        base_raw = missionfile.read_yaml(base)
    except MissionError as exc:
        raise MissionError("base", exc.message) from None
    mode = root.choice("mode", MODES, "sim")
    speed = root.number("speed", 1.0, lo=0.0, lo_open=True)
    common = _overrides(root.get("set", {}), "set")

    grid: list[tuple[str, tuple[Any, ...]]] = []
    g = root.section("grid", {})
    for key in list(g.raw):
        fpath = f"grid.{key}"
        if not isinstance(key, str):
            raise MissionError(f"grid.{key}", "an override path must be a string like 'network.loss'")
        _parse_field(key, fpath)
        values = g.get(key)
        if isinstance(values, str | bytes) or not isinstance(values, Sequence) or not values:
            raise schema.fail(fpath, "a non-empty list of values", values)
        grid.append((key, tuple(values)))
    g.done()

    cases: list[CaseSpec] = []
    if root.has("cases"):
        labels: set[str] = set()
        for k, item in enumerate(schema.sequence(root.get("cases"), "cases", min_len=1)):
            cp = schema.join("cases", k)
            sec = schema.Section(item, cp)
            ov = _overrides(sec.get("set", {}), schema.join(cp, "set"))
            default = grid_label([(o.path, o.value) for o in ov], [o.path for o in ov]) or f"case-{k}"
            text = sec.get("label", default)
            if not isinstance(text, str | int | float) or isinstance(text, bool) or str(text) == "":
                raise schema.fail(schema.join(cp, "label"), "a non-empty string", text)
            label = safe_label(str(text))
            if label in labels:
                raise MissionError(schema.join(cp, "label"), f"duplicate case label {label!r}")
            labels.add(label)
            sec.done()
            cases.append(CaseSpec(label, ov))
    if not grid and not cases:
        raise MissionError("grid", "a campaign needs a grid, a list of cases, or both")

    references: list[CaseSpec] = []
    if root.has("references"):
        refs = schema.Section(root.get("references"), "references")
        for ref_name in list(refs.raw):
            rp = schema.join("references", ref_name)
            if not isinstance(ref_name, str) or not _NAME.match(ref_name):
                raise schema.fail(rp, "a reference name of letters, digits, '.', '_' or '-'", ref_name)
            references.append(CaseSpec(ref_name, _overrides(refs.get(ref_name), rp)))
        refs.done()
        if not references:
            raise schema.fail("references", "at least one named reference", {})
    margin = root.number("margin", lo=0.0) if root.has("margin") else None
    links: str | tuple[str, ...] = LINKS_FAULTED
    app_metrics: Any = None
    if root.has("metrics"):
        links, app_metrics = _metrics(root.section("metrics"), base_raw)

    keys = [k for k, _ in grid]
    if root.has("sweep"):
        sweep = root.get("sweep")
        allowed = [k for k in keys if k != SEED_KEY] + ([CASE_AXIS] if cases else [])
        if sweep not in allowed:
            raise schema.fail("sweep", "one of " + (" | ".join(allowed) if allowed else
                                                     "(nothing: give a grid key or cases)"), sweep)
    else:
        sweep = next((k for k in keys if k != SEED_KEY), CASE_AXIS if cases else None)
    root.done()
    return Campaign(name=name, source=p, base=base, base_raw=base_raw, mode=mode, speed=speed,
                    common=common, grid=tuple(grid), cases=tuple(cases), sweep=sweep,
                    references=tuple(references), margin=margin, links=links, metrics=app_metrics)


_LINK = re.compile(r"^\s*(\d+)\s*->\s*(\d+)\s*$")


def _metrics(sec: schema.Section, base_raw: Mapping[str, Any]) -> tuple[str | tuple[str, ...], Any]:
    """``metrics:``: the runtime reads ``links``, the application the rest."""
    links: str | tuple[str, ...] = LINKS_FAULTED
    if sec.has("links"):
        p = sec.path_of("links")
        value = sec.get("links")
        if value in (LINKS_FAULTED, LINKS_ALL):
            links = value
        else:
            items = schema.sequence(value, p, min_len=1) if isinstance(value, list) else None
            if items is None:
                raise schema.fail(p, f"{LINKS_FAULTED} | {LINKS_ALL} | a list of links like '0->1' or [0, 1]", value)
            names = []
            for k, item in enumerate(items):
                if isinstance(item, list) and len(item) == 2 and all(
                        isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in item):
                    names.append(f"{item[0]}->{item[1]}")
                elif isinstance(item, str) and _LINK.match(item):
                    j, i = _LINK.match(item).groups()  # type: ignore[union-attr]
                    names.append(f"{int(j)}->{int(i)}")
                else:
                    raise schema.fail(schema.join(p, k), "a link like '0->1' or [0, 1]", item)
            links = tuple(dict.fromkeys(names))
    rest = [k for k in sec.raw if k != "links"]
    if not rest:
        sec.done()
        return links, None
    from runtime.app import PARSE_CAMPAIGN_METRICS, capability, load_app

    parse = capability(load_app(app_name(base_raw, "base")), PARSE_CAMPAIGN_METRICS)
    if parse is None:
        raise MissionError(sec.path_of(str(rest[0])), "the application computes no campaign metrics "
                                                      "(known here: links)")
    return links, parse(sec)


def _parse_field(path: Any, fpath: str) -> None:
    try:
        parse_path(path)
    except MissionError as exc:
        raise MissionError(fpath, exc.message) from None


def _overrides(raw: Any, fpath: str) -> tuple[Override, ...]:
    sec = schema.Section(raw, fpath)
    out = []
    for key in list(sec.raw):
        p = f"{fpath}.{key}"
        if not isinstance(key, str):
            raise MissionError(p, "an override path must be a string like 'network.loss'")
        _parse_field(key, p)
        out.append(Override(p, key, sec.get(key)))
    sec.done()
    return tuple(out)


def app_name(raw: Mapping[str, Any], where: str) -> str | None:
    name = raw.get("app")
    if name is not None and not isinstance(name, str):
        raise MissionError(where, f"expected an application name, got {name!r}")
    return name

