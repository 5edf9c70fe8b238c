"""``fleet campaign``: many runs of one base mission over a grid of overrides, and a table.

A campaign file names a base mission and the overrides that make each case::

    name: loss-sweep
    base: ../experiment1.yaml          # relative to the campaign file
    mode: sim                          # sim (default, cases in parallel) | run (sequential)
    speed: 10                          # mission seconds per wall second, for mode run
    set: {network.max_age: 2.0}        # applied to every case
    grid:                              # cartesian product
      network.loss: [0.0, 0.1, 0.2]
      seed: [1, 2, 3]
    cases:                             # explicit cases (x the grid when both are given)
      - {label: crash, set: {faults: [{at: 30, kind: kill, robot: 2}]}}
    sweep: network.loss                # x axis of the summary and figures
    references:                        # paired runs of the same seed, built from each case
      twin: {network.loss: 0.0}        #   the case without its fault
      no-comm: {network.loss: 1.0}     #   the case without communication
    margin: 0.01                       # passed to the application's compare_runs
    metrics:                           # links: whose loss the table reports (runtime); the
      links: faulted                   #   rest goes to the application's parse_campaign_metrics
      converged_below: 0.05

Override paths are dotted paths into the mission mapping with list indices
(``formation[0].shape.spacing``); missing intermediate mappings are created.
Every generated mission is loaded through its application before anything
runs, so a bad override fails at once naming the campaign field
(``grid.network.loss[2]: ...``). Each case runs into ``<out>/<name>/<label>/``
(a normal run directory); the campaign directory then gets ``results.csv``,
``results.md`` (one row per case), ``summary.md`` (mean, min and max over
seeds per sweep value) and, when the application has a ``plot_campaign``
method, ``figures/``. A failed case is recorded with its error; the others go
on. Exit codes: 0 every case ran, 1 some failed, 2 invalid campaign.

A reference is a case's own mission with the reference's overrides applied last;
identical missions run once (a case that already is its own twin is not run again)
into ``<out>/<name>/references/``. Each case row then gets the application's paired
metrics (``compare_runs``) against each reference, as ``<reference>.<metric>``.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import copy
import csv
import hashlib
import io
import json
import math
import multiprocessing
import os
import re
import sys
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from runtime import missionfile, schema
from runtime.errors import FleetError, MissionError

EXIT_OK, EXIT_FAIL, EXIT_INVALID = 0, 1, 2
LINKS_FAULTED, LINKS_ALL = "faulted", "all"
MODES = ("sim", "run")
SEED_KEY = "seed"
CASE_AXIS = "case"
"""``sweep: case`` puts the explicit cases on the x axis."""

_SAFE = re.compile(r"[^A-Za-z0-9._,=+-]")
_NAME = re.compile(r"^[A-Za-z0-9._-]+$")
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


# -- the campaign file --------------------------------------------------------------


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
            default = _grid_label([(o.path, o.value) for o in ov], [o.path for o in ov]) or f"case-{k}"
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
    from runtime.app import load_app

    parse = getattr(load_app(_app_name(base_raw, "base")), "parse_campaign_metrics", None)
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


# -- expanding into cases -----------------------------------------------------------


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


def _grid_label(items: Sequence[tuple[str, Any]], keys: Sequence[str]) -> str:
    names = short_names(keys)
    return ",".join(f"{names[k]}={format_value(v)}" for k, v in items)


def expand(campaign: Campaign) -> list[Case]:
    """Every case of the campaign, in order: explicit cases (if any) x the grid's product."""
    keys = campaign.grid_keys
    points: list[list[tuple[int, Any]]] = [[]]
    for _, values in campaign.grid:
        points = [p + [(i, v)] for p in points for i, v in enumerate(values)]
    specs: list[CaseSpec | None] = list(campaign.cases) or [None]
    out: list[Case] = []
    seen: dict[str, int] = {}
    for spec in specs:
        for point in points:
            items = [(k, v) for k, (_, v) in zip(keys, point, strict=True)]
            grid_ov = tuple(Override(f"grid.{k}[{i}]", k, v) for k, (i, v) in zip(keys, point, strict=True))
            parts = ([spec.label] if spec is not None else []) + ([_grid_label(items, keys)] if items else [])
            label = safe_label(",".join(parts))
            if label in seen:
                seen[label] += 1
                label = f"{label}-{seen[label]}"
            else:
                seen[label] = 1
            out.append(Case(
                index=len(out), label=label, case=spec.label if spec is not None else None,
                values=dict(items),
                overrides=campaign.common + (spec.overrides if spec is not None else ()) + grid_ov,
            ))
    return out


def case_mission(campaign: Campaign, case: Case) -> dict[str, Any]:
    """The raw mission mapping of one case: the base with the case's overrides applied."""
    raw = copy.deepcopy(campaign.base_raw)
    for ov in case.overrides:
        try:
            set_path(raw, ov.path, ov.value)
        except MissionError as exc:
            # A structural problem is the key's, not one value's: name the key.
            where = re.sub(r"\[\d+\]$", "", ov.field) if ov.field.startswith("grid.") else ov.field
            raise MissionError(where, exc.message) from None
    return raw


def _blame(case: Case, error_path: str) -> Override | None:
    """The override a mission error is about: the one at or above the failing field, else one below it."""
    def inside(path: str, parent: str) -> bool:
        return path == parent or path.startswith(parent + ".") or path.startswith(parent + "[")

    def norm(p: str) -> str:
        try:
            return format_path(parse_path(p))
        except MissionError:
            return p

    err = norm(error_path)
    if not err:
        return None
    above = [ov for ov in case.overrides if inside(err, norm(ov.path))]
    if above:
        return max(above, key=lambda ov: len(norm(ov.path)))
    below = [ov for ov in case.overrides if inside(norm(ov.path), err)]
    return below[-1] if below else None


def prepare(campaign: Campaign, cases: Sequence[Case] | None = None) -> list[tuple[Case, dict[str, Any]]]:
    """Generate and validate every case's mission; raise MissionError naming the campaign field."""
    from runtime.app import load_app

    cases = expand(campaign) if cases is None else cases
    try:
        app = load_app(_app_name(campaign.base_raw, "base"))
        app.load_mission(copy.deepcopy(campaign.base_raw), str(campaign.base))
    except FleetError as exc:
        raise MissionError("base", f"{campaign.base}: {exc}") from None
    apps: dict[str | None, Any] = {}
    out = []
    for case in cases:
        raw = case_mission(campaign, case)
        try:
            name = _app_name(raw, "app")
            app = apps[name] if name in apps else apps.setdefault(name, load_app(name))
            app.load_mission(copy.deepcopy(raw), f"{campaign.source}#{case.label}")
        except Exception as exc:  # any rejection of a generated mission is the campaign's fault
            text = str(exc) if isinstance(exc, FleetError) else f"{type(exc).__name__}: {exc}"
            ov = _blame(case, getattr(exc, "path", "")) if isinstance(exc, MissionError) else None
            if ov is not None:
                raise MissionError(ov.field, text) from None
            raise MissionError("", f"case {case.label}: {text}") from None
        out.append((case, raw))
    return out


REFERENCES_DIR = "references"


def _plain(value: Any) -> Any:
    tolist = getattr(value, "tolist", None)  # numpy arrays and scalars, in full
    return tolist() if callable(tolist) else str(value)


def _digest(resolved: Mapping[str, Any]) -> str:
    text = json.dumps(resolved, sort_keys=True, separators=(",", ":"), default=_plain)
    return hashlib.sha1(text.encode()).hexdigest()


def _resolved_digest(raw: Mapping[str, Any], source: str, apps: dict[str | None, Any]) -> str:
    """The identity of a mission: its resolved form (every default filled in), so that a
    reference that only spells out a default (``network: {}``) is the same run as the case."""
    from runtime.app import load_app

    name = _app_name(raw, "app")
    app = apps[name] if name in apps else apps.setdefault(name, load_app(name))
    return _digest(app.load_mission(copy.deepcopy(raw), source).resolved())


@dataclass
class References:
    """The reference runs of a campaign and which one each case is paired with."""

    runs: list[tuple[Case, dict[str, Any]]]
    """Reference missions that are not already a case, to run (labels under ``references/``)."""
    label_of: dict[int, dict[str, str]]
    """case index -> reference name -> run label (a case's own label when it is its own reference)."""


def prepare_references(campaign: Campaign, prepared: Sequence[tuple[Case, dict[str, Any]]]) -> References:
    """Build, deduplicate and validate every case's reference missions."""
    apps: dict[str | None, Any] = {}
    by_digest: dict[str, str] = {}
    if campaign.references:
        for case, raw in prepared:
            by_digest.setdefault(_resolved_digest(raw, f"{campaign.source}#{case.label}", apps), case.label)
    runs: list[tuple[Case, dict[str, Any]]] = []
    label_of: dict[int, dict[str, str]] = {}
    start = max((c.index for c, _ in prepared), default=-1) + 1
    for case, _raw in prepared:
        mine = label_of.setdefault(case.index, {})
        for spec in campaign.references:
            ref_case = Case(index=start + len(runs), label="", case=spec.label, values=dict(case.values),
                            overrides=case.overrides + spec.overrides)
            try:
                ref_raw = case_mission(campaign, ref_case)
                key = _resolved_digest(ref_raw, f"{campaign.source}#{spec.label}({case.label})", apps)
            except Exception as exc:
                text = str(exc) if isinstance(exc, FleetError) else f"{type(exc).__name__}: {exc}"
                ov = _blame(ref_case, getattr(exc, "path", "")) if isinstance(exc, MissionError) else None
                raise MissionError(ov.field if ov is not None else schema.join("references", spec.label),
                                   f"reference of case {case.label}: {text}") from None
            if key not in by_digest:
                label = f"{REFERENCES_DIR}/{spec.label}-{key[:10]}"
                by_digest[key] = label
                runs.append((Case(ref_case.index, label, spec.label, dict(case.values), ref_case.overrides),
                             ref_raw))
            mine[spec.label] = by_digest[key]
    return References(runs, label_of)


def _app_name(raw: Mapping[str, Any], where: str) -> str | None:
    name = raw.get("app")
    if name is not None and not isinstance(name, str):
        raise MissionError(where, f"expected an application name, got {name!r}")
    return name


# -- running ------------------------------------------------------------------------


@dataclass(frozen=True)
class CampaignConfig:
    campaign: Path
    out: Path | None = None
    """Parent of the campaign directory (default ``runs``)."""
    jobs: int | None = None
    """Parallel sim cases (default ``os.cpu_count()``); mode run is always sequential."""
    mode: str | None = None
    """Overrides the file's ``mode``."""
    progress: bool | None = None
    echo: TextIO | None = None
    """Where per-case failures are reported as they happen (default stderr)."""


@dataclass
class Outcome:
    case: Case
    ok: bool
    error: str = ""
    wall_time: float = 0.0
    summary: dict[str, Any] = field(default_factory=dict)
    paired: dict[str, Any] = field(default_factory=dict)
    """``<reference>.<metric>`` -> value: the paired metrics against each reference."""
    metrics: dict[str, Any] = field(default_factory=dict)
    """The application's metrics the campaign asked for (``metrics:``)."""


@dataclass
class CampaignResult:
    campaign: Campaign
    out_dir: Path
    outcomes: list[Outcome]
    rows: list[dict[str, Any]]
    columns: list[str]
    files: list[Path]
    figures: list[Path]
    wall_time: float
    exit_code: int
    notes: list[str] = field(default_factory=list)
    references: list[Outcome] = field(default_factory=list)
    """The reference runs that were not already cases."""

    @property
    def failed(self) -> list[Outcome]:
        return [o for o in self.outcomes + self.references if not o.ok]


def _sim_case(raw: dict[str, Any], source: str, run_dir: str) -> dict[str, Any]:
    """Run one sim case (in a worker process); never raises for the case's own failures."""
    from runtime.app import load_app
    from runtime.sim import simulate

    t0 = time.perf_counter()
    try:
        app = load_app(raw.get("app"))
        mission = app.load_mission(raw, source)
        simulate(app, mission, Path(run_dir), progress=False)
    except Exception as exc:
        Path(run_dir).mkdir(parents=True, exist_ok=True)
        (Path(run_dir) / "error.txt").write_text(traceback.format_exc())
        return {"ok": False, "error": f"{type(exc).__name__}: {exc}", "wall": time.perf_counter() - t0}
    return {"ok": True, "error": "", "wall": time.perf_counter() - t0}


def _result(fut: cf.Future[dict[str, Any]]) -> dict[str, Any]:
    exc = fut.exception()
    if exc is None:
        return fut.result()
    if isinstance(exc, cf.process.BrokenProcessPool):
        return {"ok": False, "wall": 0.0,
                "error": "the worker process died (killed, out of memory or a crash in native code)"}
    return {"ok": False, "wall": 0.0, "error": f"{type(exc).__name__}: {exc}"}


def _mp_context() -> Any:
    # Never fork: the parent may hold threads (rich, Zenoh) and open files.
    return multiprocessing.get_context("spawn")


def _run_sims(jobs_in: list[tuple[Case, dict[str, Any], Path]], source: Path, jobs: int,
              done: Callable[[Case, dict[str, Any]], None]) -> None:
    """Run sim cases over a process pool; a worker that dies takes only its own case down."""
    pending = {c.index: (c, raw, d) for c, raw, d in jobs_in}
    workers = max(1, min(jobs, len(pending)))
    ex = cf.ProcessPoolExecutor(max_workers=workers, mp_context=_mp_context())
    try:
        futs = {ex.submit(_sim_case, raw, f"{source}#{c.label}", str(d)): c
                for c, raw, d in pending.values()}
        for fut in cf.as_completed(futs):
            if isinstance(fut.exception(), cf.process.BrokenProcessPool):
                break
            c = futs[fut]
            pending.pop(c.index)
            done(c, _result(fut))
        for fut, c in futs.items():  # cases that finished before the pool broke still count
            if (c.index in pending and fut.done() and not fut.cancelled()
                    and not isinstance(fut.exception(), cf.process.BrokenProcessPool)):
                pending.pop(c.index)
                done(c, _result(fut))
    except BaseException:
        ex.shutdown(wait=False, cancel_futures=True)
        raise
    ex.shutdown(wait=True, cancel_futures=True)
    if not pending:
        return
    # A worker died (killed, out of memory, a crash in native code) and broke the pool; it is
    # not known which case it ran, so the rest run one per process to find the culprit.
    def isolated(item: tuple[Case, dict[str, Any], Path]) -> tuple[Case, dict[str, Any]]:
        c, raw, d = item
        with cf.ProcessPoolExecutor(max_workers=1, mp_context=_mp_context()) as one:
            fut = one.submit(_sim_case, raw, f"{source}#{c.label}", str(d))
            cf.wait([fut])
            return c, _result(fut)

    items = sorted(pending.values(), key=lambda it: it[0].index)
    with cf.ThreadPoolExecutor(max_workers=workers) as threads:
        for c, res in threads.map(isolated, items):
            done(c, res)


def _run_real(item: tuple[Case, dict[str, Any], Path], mission_dir: Path, speed: float) -> dict[str, Any]:
    import yaml

    from runtime.launcher import RunConfig, launch

    case, raw, run_dir = item
    t0 = time.perf_counter()
    mfile = mission_dir / f"{case.label}.yaml"
    mfile.parent.mkdir(parents=True, exist_ok=True)
    mfile.write_text(yaml.safe_dump(raw, sort_keys=False))
    run_dir.mkdir(parents=True, exist_ok=True)
    try:
        with (run_dir / "launcher.log").open("w") as log:
            res = launch(RunConfig(mission=mfile, out=run_dir, speed=speed, progress=False, echo=log))
    except FleetError as exc:
        return {"ok": False, "error": str(exc), "wall": time.perf_counter() - t0}
    if res.exit_code == 130:
        raise KeyboardInterrupt
    if res.exit_code != 0:
        last = next((e for e in reversed(res.events) if e.strip()), "")
        why = last.splitlines()[0] if last else "see launcher.log"
        return {"ok": False, "error": f"fleet run exited with code {res.exit_code}: {why}",
                "wall": time.perf_counter() - t0}
    return {"ok": True, "error": "", "wall": time.perf_counter() - t0}


def run_campaign(cfg: CampaignConfig) -> CampaignResult:
    """Validate every case, run them, write the tables and figures."""
    from runtime.progress import LazyProgress

    t_start = time.perf_counter()
    camp = load_campaign(cfg.campaign)
    if cfg.mode is not None:
        if cfg.mode not in MODES:
            raise FleetError(f"--mode: expected one of {' | '.join(MODES)}, got {cfg.mode!r}")
        camp = _replace_mode(camp, cfg.mode)
    jobs = cfg.jobs if cfg.jobs is not None else (os.cpu_count() or 1)
    if jobs < 1:
        raise FleetError(f"--jobs: expected an integer >= 1, got {jobs}")
    prepared = prepare(camp)  # everything is validated before anything runs
    refs = prepare_references(camp, prepared)
    out_dir = Path(cfg.out if cfg.out is not None else "runs") / camp.name
    out_dir.mkdir(parents=True, exist_ok=True)
    echo = cfg.echo if cfg.echo is not None else sys.stderr

    outcomes: dict[int, Outcome] = {}
    total = len(prepared) + len(refs.runs)
    with LazyProgress(total, f"campaign {camp.name}", enabled=cfg.progress, unit="runs",
                      interval=0.0, delay=0.0) as bar:
        if bar.enabled and bar.plain:  # a pipe or a log: say what is coming, then one line per run
            workers = 1 if camp.mode == "run" else max(1, min(jobs, total))
            print(f"campaign {camp.name}: {total} runs ({len(prepared)} cases, {len(refs.runs)} references), "
                  f"mode {camp.mode}, {workers} at a time", file=bar.stream, flush=True)

        def done(case: Case, res: dict[str, Any]) -> None:
            o = Outcome(case, bool(res["ok"]), str(res.get("error", "")), float(res.get("wall", 0.0)))
            o.summary = _read_summary(out_dir / case.label)
            if o.ok and not o.summary:
                o.ok, o.error = False, "no summary.json was written"
            outcomes[case.index] = o
            if not o.ok:
                print(f"fleet campaign: case {case.label} failed: {o.error}", file=echo, flush=True)
            failed = sum(not x.ok for x in outcomes.values())
            info = f"{failed} failed" if failed else ""
            if bar.plain:
                info = f"{case.label} {'ok' if o.ok else 'FAILED'} in {o.wall_time:.1f} s" + (f"; {info}" if info else "")
            bar.update(len(outcomes), info)

        items = [(c, raw, out_dir / c.label) for c, raw in list(prepared) + refs.runs]
        for _, _, d in items:
            for stale in ("summary.json", "error.txt", "run.mcap"):  # left by an earlier run of this campaign
                (d / stale).unlink(missing_ok=True)
        if camp.mode == "sim":
            _run_sims(items, camp.source, jobs, done)
        else:
            for item in items:
                done(item[0], _run_real(item, out_dir / "missions", camp.speed))

    ordered = [outcomes[c.index] for c, _ in prepared]
    ref_outcomes = [outcomes[c.index] for c, _ in refs.runs]
    notes: list[str] = []
    paired_failed = False
    if camp.references:
        paired_failed = _pair(camp, out_dir, ordered, ref_outcomes, refs, notes, echo)
    paired_failed = _app_metrics(camp, out_dir, ordered, notes, echo) or paired_failed
    rows, columns = build_rows(camp, ordered)
    files = write_tables(camp, out_dir, rows, columns, ref_outcomes)
    figures: list[Path] = []
    figures_failed = False
    try:
        from runtime.app import load_app

        plot = getattr(load_app(_app_name(camp.base_raw, "base")), "plot_campaign", None)
        if plot is None:
            notes.append("the application draws no campaign figures (no plot_campaign)")
        elif any(r["status"] == "ok" for r in rows):
            figures = list(plot(rows, out_dir / "figures", camp.sweep))
    except Exception as exc:  # the tables are written; a figure bug must not hide them
        figures_failed = True
        notes.append(f"figures failed: {type(exc).__name__}: {exc}")
        print(f"fleet campaign: figures failed: {type(exc).__name__}: {exc}", file=echo, flush=True)
    failed = any(not o.ok for o in ordered + ref_outcomes) or paired_failed
    return CampaignResult(camp, out_dir, ordered, rows, columns, files, figures,
                          time.perf_counter() - t_start, EXIT_FAIL if failed or figures_failed else EXIT_OK,
                          notes, ref_outcomes)


def _pair(camp: Campaign, out_dir: Path, ordered: Sequence[Outcome], ref_outcomes: Sequence[Outcome],
          refs: References, notes: list[str], echo: TextIO) -> bool:
    """Fill each outcome's ``paired`` metrics; return True if a comparison could not be made."""
    from runtime.app import load_app

    compare = getattr(load_app(_app_name(camp.base_raw, "base")), "compare_runs", None)
    if compare is None:
        notes.append("the application computes no paired metrics (no compare_runs): references not compared")
        return True
    status = {o.case.label: o for o in list(ordered) + list(ref_outcomes)}
    bad = False
    for o in ordered:
        if not o.ok:
            continue
        for name, label in refs.label_of[o.case.index].items():
            ref = status[label]
            if not ref.ok:
                o.paired[f"{name}.status"] = "failed"
                continue
            try:
                metrics = compare(out_dir / o.case.label, out_dir / label, camp.margin)
            except Exception as exc:  # one bad pair must not hide the table
                bad = True
                o.paired[f"{name}.status"] = "failed"
                msg = f"paired metrics of {o.case.label} against {name} failed: {type(exc).__name__}: {exc}"
                notes.append(msg)
                print(f"fleet campaign: {msg}", file=echo, flush=True)
                continue
            o.paired[f"{name}.status"] = "ok"
            o.paired[f"{name}.run"] = label
            for k, v in metrics.items():
                o.paired[f"{name}.{k}"] = v
    return bad


def _app_metrics(camp: Campaign, out_dir: Path, ordered: Sequence[Outcome], notes: list[str],
                 echo: TextIO) -> bool:
    """Fill each ok outcome's ``metrics``; return True if one could not be computed."""
    from runtime.app import load_app

    compute = getattr(load_app(_app_name(camp.base_raw, "base")), "campaign_metrics", lambda _d, _s: {})
    bad = False
    for o in ordered:
        if not o.ok:
            continue
        try:
            o.metrics = dict(compute(out_dir / o.case.label, camp.metrics))
        except Exception as exc:  # one bad run must not hide the table
            bad = True
            msg = f"metrics of {o.case.label} failed: {type(exc).__name__}: {exc}"
            notes.append(msg)
            print(f"fleet campaign: {msg}", file=echo, flush=True)
    return bad


def _replace_mode(camp: Campaign, mode: str) -> Campaign:
    from dataclasses import replace

    return replace(camp, mode=mode)


def _read_summary(run_dir: Path) -> dict[str, Any]:
    try:
        data = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


# -- tables -------------------------------------------------------------------------


def _num(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    v = float(value)
    return v if math.isfinite(v) else None


def _count(value: Any) -> int:
    if isinstance(value, Mapping):
        return sum(_count(v) for v in value.values())
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return 0
    return int(value)


def link_loss(net: Mapping[str, Any], links: str | Sequence[str] = LINKS_FAULTED
              ) -> tuple[list[str], float | None, float | None]:
    """(link names, measured loss, configured loss) over a set of links, from the
    ``network.links`` section of a summary: ``faulted`` (the links with a configured loss or
    partition), ``all``, or the named links (``"j->i"``). Each link's loss is weighted by the
    messages it carried while not cut (its offered messages x (1 - measured partition)).
    None when no such link carried a message."""
    per = net.get("links")
    per = per if isinstance(per, Mapping) else {}

    def val(s: Mapping[str, Any], k: str) -> float:
        v = _num(s.get(k))
        return v if v is not None else 0.0

    if links == LINKS_ALL:
        names = list(per)
    elif links == LINKS_FAULTED:
        names = [k for k, s in per.items() if isinstance(s, Mapping)
                 and (val(s, "expected_loss") > 0 or val(s, "expected_partition") > 0)]
    else:
        names = [k for k in links if k in per]
    lost = carried = expected = 0.0
    for k in names:
        s = per[k]
        up = val(s, "offered") * (1.0 - val(s, "measured_partition"))
        loss = _num(s.get("measured_loss"))
        if up <= 0 or loss is None:
            continue
        carried += up
        lost += loss * up
        expected += val(s, "expected_loss") * up
    if carried <= 0:
        return names, None, None
    return names, lost / carried, expected / carried


def summary_metrics(summary: Mapping[str, Any], links: str | Sequence[str] = LINKS_FAULTED) -> dict[str, Any]:
    """The table's numbers from one run's summary.json.

    ``<error>.settled_max`` and ``<error>.peak`` for every entry of ``errors``;
    ``input_peak``; the fault injector's ``network`` counters (0 / None if absent); and
    the loss on the campaign's links (:func:`link_loss`): ``net.links`` (their names),
    ``net.links_loss`` (measured) and ``net.links_configured_loss``.
    """
    out: dict[str, Any] = {}
    errors = summary.get("errors")
    errors = errors if isinstance(errors, Mapping) else {}
    for name, stats in errors.items():
        stats = stats if isinstance(stats, Mapping) else {}
        out[f"{name}.settled_max"] = _num(stats.get("settled_max"))
        out[f"{name}.peak"] = _num(stats.get("peak"))
    inputs = summary.get("inputs")
    out["input_peak"] = _num(inputs.get("peak")) if isinstance(inputs, Mapping) else None
    net = summary.get("network")
    net = net if isinstance(net, Mapping) else {}
    out["net.offered"] = _count(net.get("offered"))
    out["net.dropped"] = _count(net.get("dropped"))
    out["net.measured_loss"] = _num(net.get("measured_loss"))
    names, measured, configured = link_loss(net, links)
    out["net.links"] = " ".join(names) if names else None
    out["net.links_loss"] = measured
    out["net.links_configured_loss"] = configured
    rec = summary.get("recovery")
    if isinstance(rec, list) and rec:
        times = [_num(r.get("recovery_time")) if isinstance(r, Mapping) else None for r in rec]
        out["recovery_time"] = max(t for t in times if t is not None) if all(t is not None for t in times) else None
    return out


def _series(camp: Campaign, case: Case) -> str:
    parts = []
    if case.case is not None and camp.sweep != CASE_AXIS:
        parts.append(case.case)
    names = short_names(camp.grid_keys) if camp.grid else {}
    parts += [f"{names[k]}={format_value(v)}" for k, v in case.values.items()
              if k not in (SEED_KEY, camp.sweep)]
    return ",".join(parts)


def build_rows(camp: Campaign, outcomes: Sequence[Outcome]) -> tuple[list[dict[str, Any]], list[str]]:
    """One row per case and the table's column order.

    A row holds ``label``, ``case`` (with explicit cases), one column per grid key,
    ``status`` (ok | failed), the metrics of :func:`summary_metrics` and the paired
    metrics against each reference (``<reference>.<metric>``), ``wall_time_s``
    and ``error``; plus ``series`` (the non-seed overrides other than the sweep, which
    the summary and figures keep apart) and ``sweep_value`` (not in the CSV).
    """
    metric_cols: list[str] = []
    per: list[dict[str, Any]] = []
    for o in outcomes:
        m = summary_metrics(o.summary, camp.links) if o.summary else {}
        m.update(o.metrics)
        m.update(o.paired)
        per.append(m)
        for k in m:
            if k not in metric_cols:
                metric_cols.append(k)
    if not metric_cols:
        metric_cols = list(summary_metrics({}))
    columns = ["label"] + (["case"] if camp.cases else []) + list(camp.grid_keys) + ["status"]
    columns += metric_cols + ["wall_time_s", "error"]
    rows = []
    for o, m in zip(outcomes, per, strict=True):
        row: dict[str, Any] = {"label": o.case.label}
        if camp.cases:
            row["case"] = o.case.case
        row.update(o.case.values)
        row["status"] = "ok" if o.ok else "failed"
        for k in metric_cols:
            row[k] = m.get(k)
        row["wall_time_s"] = o.wall_time
        row["error"] = o.error
        row["series"] = _series(camp, o.case)
        row["sweep_value"] = (o.case.case if camp.sweep == CASE_AXIS
                              else o.case.values.get(camp.sweep) if camp.sweep else None)
        rows.append(row)
    return rows, columns


def _csv_cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)  # round-trips exactly: the table equals summary.json
    if isinstance(value, int | str):
        return str(value)
    return json.dumps(value, separators=(",", ":"), sort_keys=True, default=str)


def _md_cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.4g}"
    return format_value(value).replace("|", "\\|")


def _metric_columns(columns: Sequence[str]) -> list[str]:
    start = columns.index("status") + 1
    return [c for c in columns[start:] if c not in ("wall_time_s", "error", "net.links")
            and not c.endswith((".status", ".run"))]


def write_tables(camp: Campaign, out_dir: Path, rows: Sequence[Mapping[str, Any]],
                 columns: Sequence[str], references: Sequence[Outcome] = ()) -> list[Path]:
    """Write results.csv, results.md and summary.md; return their paths."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_csv_cell(r.get(c)) for c in columns])
    csv_path = out_dir / "results.csv"
    csv_path.write_text(buf.getvalue())

    ok = sum(r["status"] == "ok" for r in rows)
    head = (f"campaign `{camp.source}`, base `{_rel(camp.base, Path.cwd())}`, mode {camp.mode}, {len(rows)} cases "
            f"({ok} ok, {len(rows) - ok} failed)")
    md_cols = [c for c in columns if c != "error" and not c.endswith(".run")]  # the CSV has them
    lines = [f"# Campaign {camp.name}: results", "", head, "",
             "| " + " | ".join(md_cols) + " |", "|" + "---|" * len(md_cols)]
    for r in rows:
        lines.append("| " + " | ".join(_md_cell(r.get(c)) for c in md_cols) + " |")
    if references:
        lines += ["", "## Reference runs", "", "| run | reference | status |", "|---|---|---|"]
        lines += [f"| {o.case.label} | {o.case.case} | {'ok' if o.ok else 'failed'} |" for o in references]
    failures = [r for r in rows if r["status"] != "ok"]
    failures += [{"label": o.case.label, "error": o.error} for o in references if not o.ok]
    if failures:
        lines += ["", "## Failed cases", ""]
        lines += [f"- `{r['label']}`: {r['error']}" for r in failures]
    md_path = out_dir / "results.md"
    md_path.write_text("\n".join(lines) + "\n")

    sum_path = out_dir / "summary.md"
    sum_path.write_text(summary_markdown(camp, rows, _metric_columns(columns)))
    return [csv_path, md_path, sum_path]


def _rel(path: Path, start: Path) -> str:
    try:
        rel = os.path.relpath(path, start)
    except ValueError:  # another drive
        return str(path)
    return str(path) if rel.startswith("..") else rel


def aggregate(rows: Sequence[Mapping[str, Any]], metrics: Sequence[str]) -> list[dict[str, Any]]:
    """Group rows by (series, sweep value) in order of appearance; per metric mean/min/max over ok rows.

    Each group: ``series``, ``sweep_value``, ``runs`` (rows in it), ``ok`` (rows that ran)
    and ``stats[metric] = (mean, min, max, count)`` over the rows where the metric is defined.
    """
    groups: dict[tuple[str, str], dict[str, Any]] = {}
    for r in rows:
        key = (str(r.get("series", "")), format_value(r.get("sweep_value")))
        g = groups.setdefault(key, {"series": r.get("series", ""), "sweep_value": r.get("sweep_value"),
                                    "runs": 0, "ok": 0, "values": {m: [] for m in metrics}})
        g["runs"] += 1
        if r.get("status") == "ok":
            g["ok"] += 1
            for m in metrics:
                v = _num(r.get(m))
                if v is not None:
                    g["values"][m].append(v)
    out = []
    for g in groups.values():
        vals = g.pop("values")
        g["stats"] = {m: ((sum(v) / len(v), min(v), max(v), len(v)) if v else (None, None, None, 0))
                      for m, v in vals.items()}
        out.append(g)
    return out


def summary_markdown(camp: Campaign, rows: Sequence[Mapping[str, Any]], metrics: Sequence[str]) -> str:
    seeds = [format_value(v) for v in dict(camp.grid).get(SEED_KEY, ())]
    groups = aggregate(rows, metrics)
    axis = camp.sweep or "all"
    lines = [f"# Campaign {camp.name}: summary over seeds", "",
             f"Sweep `{axis}`" + (f"; seeds {', '.join(seeds)}" if seeds else "") +
             f"; {len(rows)} cases. Each cell: mean [min, max] over the runs that finished, or "
             "the value when they all agree (over the runs where it is defined).", ""]
    show_series = any(g["series"] for g in groups)
    cols = (["series"] if show_series else []) + [axis, "ok/runs"] + list(metrics)
    lines += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for g in groups:
        cells = ([g["series"]] if show_series else []) + [
            _md_cell(g["sweep_value"]) if camp.sweep else "all", f"{g['ok']}/{g['runs']}"]
        for m in metrics:
            mean, lo, hi, n = g["stats"][m]
            if n == 0:
                cells.append("")
            elif lo == hi:
                cells.append(f"{mean:.4g}")
            else:
                cells.append(f"{mean:.4g} [{lo:.4g}, {hi:.4g}]")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# -- the command --------------------------------------------------------------------


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``fleet campaign`` to the ``fleet`` command's subparsers."""
    c = subparsers.add_parser("campaign", help="run a mission over a grid of overrides; tables and figures")
    c.add_argument("campaign", type=Path)
    c.add_argument("--out", type=Path, help="parent of the campaign directory (default runs)")
    c.add_argument("--jobs", type=int, help="sim cases in parallel (default: the number of CPUs)")
    c.add_argument("--mode", choices=MODES, help="override the campaign's mode")
    c.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="show a progress bar (default: on a terminal)")
    return c


def cmd_campaign(args: argparse.Namespace) -> int:
    res = run_campaign(CampaignConfig(campaign=args.campaign, out=args.out, jobs=args.jobs,
                                      mode=args.mode, progress=args.progress))
    n, bad = len(res.outcomes), sum(not o.ok for o in res.outcomes)
    print(f"{res.campaign.name}: {n} cases ({n - bad} ok, {bad} failed) in {res.wall_time:.1f} s",
          flush=True)
    if res.campaign.references:
        nr, rbad = len(res.references), sum(not o.ok for o in res.references)
        print(f"  references: {', '.join(r.label for r in res.campaign.references)}; {nr} further runs "
              f"({nr - rbad} ok, {rbad} failed)", flush=True)
    for o in res.failed:
        print(f"  failed: {o.case.label}: {o.error}", flush=True)
    for note in res.notes:
        print(f"  {note}", flush=True)
    if res.figures:
        print(f"  figures: {len(res.figures)} in {res.out_dir / 'figures'}", flush=True)
    print(f"results: {res.out_dir / 'results.md'}", flush=True)
    return res.exit_code
