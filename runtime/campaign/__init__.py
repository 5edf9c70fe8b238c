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
on. Exit codes (:mod:`runtime.exitcodes`): 0 every case ran, 1 some failed, 2 invalid
campaign, 130 interrupted.

A reference is a case's own mission with the reference's overrides applied last;
identical missions run once (a case that already is its own twin is not run again)
into ``<out>/<name>/references/``. Each case row then gets the application's paired
metrics (``compare_runs``) against each reference, as ``<reference>.<metric>``.

The parts: :mod:`~runtime.campaign.overrides` (the dotted-path language and labels),
:mod:`~runtime.campaign.spec` (the campaign file), :mod:`~runtime.campaign.expand`
(cases, their missions and references), :mod:`~runtime.campaign.executors` (where runs
execute), :mod:`~runtime.campaign.execute` (running a campaign),
:mod:`~runtime.campaign.tables` (results and summary) and :mod:`~runtime.campaign.cli`
(``fleet campaign``).
"""

from runtime.campaign.cli import add_parser, cmd_campaign
from runtime.campaign.execute import CampaignConfig, CampaignResult, Outcome, run_campaign
from runtime.campaign.expand import (
    REFERENCES_DIR,
    References,
    case_mission,
    expand,
    prepare,
    prepare_references,
)
from runtime.campaign.overrides import (
    format_path,
    format_value,
    get_path,
    parse_path,
    safe_label,
    set_path,
    short_names,
)
from runtime.campaign.spec import (
    CASE_AXIS,
    LINKS_ALL,
    LINKS_FAULTED,
    MODES,
    SEED_KEY,
    Campaign,
    Case,
    CaseSpec,
    Override,
    load_campaign,
)
from runtime.campaign.tables import aggregate, build_rows, link_loss, summary_metrics, write_tables

__all__ = [
    "CASE_AXIS", "LINKS_ALL", "LINKS_FAULTED", "MODES", "REFERENCES_DIR", "SEED_KEY",
    "Campaign", "CampaignConfig", "CampaignResult", "Case", "CaseSpec", "Outcome", "Override",
    "References", "add_parser", "aggregate", "build_rows", "case_mission", "cmd_campaign",
    "expand", "format_path", "format_value", "get_path", "link_loss", "load_campaign",
    "parse_path", "prepare", "prepare_references", "run_campaign", "safe_label", "set_path",
    "short_names", "summary_metrics", "write_tables",
]
