"""The campaign's tables: one row per case (results.csv, results.md) and the summary over
seeds (summary.md). The runtime's own columns are the network's; the rest are the
application's (its ``summary_metrics``, ``campaign_metrics`` and ``compare_runs``)."""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from runtime.campaign.overrides import format_value, short_names
from runtime.campaign.spec import CASE_AXIS, LINKS_ALL, LINKS_FAULTED, SEED_KEY, Campaign, Case

if TYPE_CHECKING:
    from runtime.campaign.execute import Outcome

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


AppMetrics = Callable[[Mapping[str, Any]], Mapping[str, Any]]
"""An application's columns from one run's summary.json (``CampaignApp.summary_metrics``)."""


def summary_metrics(summary: Mapping[str, Any], links: str | Sequence[str] = LINKS_FAULTED,
                    app_metrics: AppMetrics | None = None) -> dict[str, Any]:
    """The table's numbers from one run's summary.json.

    First the application's (``app_metrics``, its declared ``summary_metrics``: nothing when it has
    none), then the runtime's: the fault injector's ``network`` counters (0 / None if
    absent) and the loss on the campaign's links (:func:`link_loss`): ``net.links`` (their
    names), ``net.links_loss`` (measured) and ``net.links_configured_loss``.
    """
    out: dict[str, Any] = dict(app_metrics(summary)) if app_metrics is not None else {}
    net = summary.get("network")
    net = net if isinstance(net, Mapping) else {}
    out["net.offered"] = _count(net.get("offered"))
    out["net.dropped"] = _count(net.get("dropped"))
    out["net.measured_loss"] = _num(net.get("measured_loss"))
    names, measured, configured = link_loss(net, links)
    out["net.links"] = " ".join(names) if names else None
    out["net.links_loss"] = measured
    out["net.links_configured_loss"] = configured
    return out


def _series(camp: Campaign, case: Case) -> str:
    parts = []
    if case.case is not None and camp.sweep != CASE_AXIS:
        parts.append(case.case)
    names = short_names(camp.grid_keys) if camp.grid else {}
    parts += [f"{names[k]}={format_value(v)}" for k, v in case.values.items()
              if k not in (SEED_KEY, camp.sweep)]
    return ",".join(parts)


def build_rows(camp: Campaign, outcomes: Sequence[Outcome], app_metrics: AppMetrics | None = None
               ) -> tuple[list[dict[str, Any]], list[str]]:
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
        m = summary_metrics(o.summary, camp.links, app_metrics) if o.summary else {}
        m.update(o.metrics)
        m.update(o.paired)
        per.append(m)
        for k in m:
            if k not in metric_cols:
                metric_cols.append(k)
    if not metric_cols:
        metric_cols = list(summary_metrics({}, camp.links, app_metrics))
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

