"""Running a campaign: validate every case, run them, then the tables and figures."""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

from runtime.app import CAMPAIGN_METRICS, COMPARE_RUNS, PLOT_CAMPAIGN, SUMMARY_METRICS, capability
from runtime.campaign import executors
from runtime.campaign.expand import References, prepare, prepare_references
from runtime.campaign.spec import MODES, Campaign, Case, app_name, load_campaign
from runtime.campaign.tables import build_rows, write_tables
from runtime.errors import FleetError
from runtime.exitcodes import EXIT_FAIL, EXIT_OK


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
    executor: str | None = None
    """Where sim cases run: ``local`` (default: a process pool of ``jobs``), ``dask`` (with
    ``scheduler``) or ``dask-local:N`` (see :func:`runtime.campaign.executors.parse_executor`)."""
    scheduler: str | None = None
    """The Dask scheduler's address for ``executor="dask"``."""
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


def _app(camp: Campaign) -> Any:
    from runtime.app import load_app  # numpy and the app only when a campaign runs

    return load_app(app_name(camp.base_raw, "base"))


def _capability(camp: Campaign, name: str) -> Any:
    """The campaign's application's optional method ``name``, if it declares it (else None)."""
    return capability(_app(camp), name)


def run_campaign(cfg: CampaignConfig) -> CampaignResult:
    """Validate every case, run them, write the tables and figures."""
    from runtime.progress import LazyProgress

    t_start = time.perf_counter()
    camp = load_campaign(cfg.campaign)
    if cfg.mode is not None:
        if cfg.mode not in MODES:
            raise FleetError(f"--mode: expected one of {' | '.join(MODES)}, got {cfg.mode!r}")
        camp = replace(camp, mode=cfg.mode)
    jobs = cfg.jobs if cfg.jobs is not None else (os.cpu_count() or 1)
    if jobs < 1:
        raise FleetError(f"--jobs: expected an integer >= 1, got {jobs}")
    where = executors.parse_executor(cfg.executor, cfg.scheduler)
    if where.dask and camp.mode != "sim":
        raise FleetError("--executor: mode run runs its cases here, one after the other; "
                         "a Dask cluster runs sim cases only")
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
            at = where.describe() if where.dask else f"{workers} at a time"
            print(f"campaign {camp.name}: {total} runs ({len(prepared)} cases, {len(refs.runs)} references), "
                  f"mode {camp.mode}, {at}", file=bar.stream, flush=True)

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
        if camp.mode == "sim" and where.dask:
            from runtime.campaign.cluster import run_dask

            run_dask(items, camp.source, where, done, out_dir)
        elif camp.mode == "sim":
            executors.run_pool(items, camp.source, jobs, done)
        else:
            for item in items:
                done(item[0], executors.run_real(item, out_dir / "missions", camp.speed))

    ordered = [outcomes[c.index] for c, _ in prepared]
    ref_outcomes = [outcomes[c.index] for c, _ in refs.runs]
    notes: list[str] = []
    paired_failed = False
    if camp.references:
        paired_failed = _pair(camp, out_dir, ordered, ref_outcomes, refs, notes, echo)
    # The app's metrics of every run (contacts, ...), and those the campaign names in metrics:.
    paired_failed = _app_metrics(camp, out_dir, ordered, notes, echo) or paired_failed
    # The application's columns from each summary.json (optional: else only the network's).
    app_columns = _capability(camp, SUMMARY_METRICS)
    rows, columns = build_rows(camp, ordered, app_columns)
    files = write_tables(camp, out_dir, rows, columns, ref_outcomes)
    figures: list[Path] = []
    figures_failed = False
    try:
        plot = _capability(camp, PLOT_CAMPAIGN)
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
    compare = _capability(camp, COMPARE_RUNS)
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
    compute: Callable[..., Any] = _capability(camp, CAMPAIGN_METRICS) or (lambda _d, _s: {})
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


def _read_summary(run_dir: Path) -> dict[str, Any]:
    try:
        data = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}

