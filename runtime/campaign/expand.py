"""Expanding a campaign into its cases and their missions, validated before anything runs,
and the paired reference missions built from each case."""

from __future__ import annotations

import copy
import hashlib
import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from runtime import schema
from runtime.campaign.overrides import format_path, grid_label, parse_path, safe_label, set_path
from runtime.campaign.spec import Campaign, Case, CaseSpec, Override, app_name
from runtime.errors import FleetError, MissionError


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
            parts = ([spec.label] if spec is not None else []) + ([grid_label(items, keys)] if items else [])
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
        app = load_app(app_name(campaign.base_raw, "base"))
        app.load_mission(copy.deepcopy(campaign.base_raw), str(campaign.base))
    except FleetError as exc:
        raise MissionError("base", f"{campaign.base}: {exc}") from None
    apps: dict[str | None, Any] = {}
    out = []
    for case in cases:
        raw = case_mission(campaign, case)
        try:
            name = app_name(raw, "app")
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

    name = app_name(raw, "app")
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

