"""``fleet campaign``: its arguments and what it prints."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from runtime.campaign.execute import CampaignConfig, run_campaign
from runtime.campaign.executors import EXECUTORS
from runtime.campaign.spec import MODES


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``fleet campaign`` to the ``fleet`` command's subparsers."""
    c = subparsers.add_parser("campaign", help="run a mission over a grid of overrides; tables and figures")
    c.add_argument("campaign", type=Path)
    c.add_argument("--out", type=Path, help="parent of the campaign directory (default runs)")
    c.add_argument("--jobs", type=int, help="sim cases in parallel (default: the number of CPUs)")
    c.add_argument("--mode", choices=MODES, help="override the campaign's mode")
    c.add_argument("--executor", metavar="|".join(EXECUTORS),
                   help="where sim cases run: local (default, a process pool of --jobs), dask (the "
                        "cluster of --scheduler) or dask-local:N (N worker processes on loopback)")
    c.add_argument("--scheduler", metavar="ADDR", help="the Dask scheduler for --executor dask, e.g. tcp://HOST:8786")
    c.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="show a progress bar (default: on a terminal)")
    return c


def cmd_campaign(args: argparse.Namespace) -> int:
    res = run_campaign(CampaignConfig(campaign=args.campaign, out=args.out, jobs=args.jobs,
                                      mode=args.mode, progress=args.progress,
                                      executor=args.executor, scheduler=args.scheduler))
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
