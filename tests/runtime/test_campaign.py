"""``fleet campaign``: override paths, grid expansion, fail-fast validation, tables, figures."""

from __future__ import annotations

import argparse
import copy
import csv
import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from robots.app import FormationApp
from robots.campaign_plots import plot_campaign
from runtime import campaign, cli
from runtime.errors import MissionError
from tests.conftest import CONFIGS

QUICK = CONFIGS / "quick.yaml"
CAMPAIGNS = CONFIGS / "campaigns"
SAFE = re.compile(r"^[A-Za-z0-9._,=+-]+$")


# -- helpers ------------------------------------------------------------------------


class FailingApp(FormationApp):
    """The formation app, except that seed 13 raises and seed 14 kills its process."""

    def robot(self, mission: Any, robot_id: int) -> Any:
        if mission.seed == 13:
            raise RuntimeError("robot program refused seed 13")
        if mission.seed == 14:
            os._exit(7)  # a crash no exception handler sees (native code, the OOM killer)
        return super().robot(mission, robot_id)


@pytest.fixture
def fleet(monkeypatch: pytest.MonkeyPatch) -> Any:
    """``runtime.cli.main`` with ``campaign`` registered (whether or not cli.py wires it yet)."""
    original = cli._parser

    def parser() -> argparse.ArgumentParser:
        p = original()
        sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
        if "campaign" not in sub.choices:
            campaign.add_parser(sub)
        return p

    monkeypatch.setattr(cli, "_parser", parser)
    monkeypatch.setitem(cli.COMMANDS, "campaign", campaign.cmd_campaign)
    return cli.main


@pytest.fixture
def with_plots(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(FormationApp, "plot_campaign",
                        lambda self, rows, out_dir, sweep: plot_campaign(rows, out_dir, sweep),
                        raising=False)


def write_campaign(tmp_path: Path, body: dict[str, Any], name: str = "c.yaml") -> Path:
    body = {"base": str(QUICK), **body}
    p = tmp_path / name
    p.write_text(yaml.safe_dump(body, sort_keys=False))
    return p


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def table_rows(md: str) -> list[list[str]]:
    """Data rows of the first markdown table in ``md``."""
    lines = [ln for ln in md.splitlines() if ln.startswith("|")]
    return [[c.strip() for c in ln.strip("|").split("|")] for ln in lines[2:]]


# -- dotted override paths ------------------------------------------------------------


def test_parse_path_splits_keys_and_indices() -> None:
    assert campaign.parse_path("network.loss") == ("network", "loss")
    assert campaign.parse_path("formation[0].shape.spacing") == ("formation", 0, "shape", "spacing")
    assert campaign.parse_path("a[1][2].b") == ("a", 1, 2, "b")
    assert campaign.format_path(("formation", 0, "shape", "spacing")) == "formation[0].shape.spacing"
    for bad in ("", "a..b", "a[x]", "a[-1]", "[0]", "a.", "a[1"):
        with pytest.raises(MissionError):
            campaign.parse_path(bad)


def test_set_path_creates_intermediate_mappings() -> None:
    doc: dict[str, Any] = {"name": "m", "network": None}
    campaign.set_path(doc, "network.delay.mean", 0.3)
    campaign.set_path(doc, "network.delay.jitter", 0.05)
    campaign.set_path(doc, "plant.localization_noise", 0.01)
    assert doc == {"name": "m", "network": {"delay": {"mean": 0.3, "jitter": 0.05}},
                   "plant": {"localization_noise": 0.01}}


def test_set_path_list_indices_touch_only_that_entry() -> None:
    raw = yaml.safe_load((CONFIGS / "experiment1.yaml").read_text())
    before = copy.deepcopy(raw)
    campaign.set_path(raw, "formation[0].shape.spacing", 0.5)
    campaign.set_path(raw, "topology[1].at", 40)
    assert raw["formation"][0]["shape"] == {**before["formation"][0]["shape"], "spacing": 0.5}
    assert raw["topology"][1] == {"at": 40, "preset": "reverse_ring"}
    assert raw["topology"][0] == before["topology"][0]
    raw["formation"][0]["shape"]["spacing"] = before["formation"][0]["shape"]["spacing"]
    raw["topology"][1]["at"] = 57
    assert raw == before


@pytest.mark.parametrize(("path", "words"), [
    ("formation[3].shape.spacing", ["index 3", "out of range", "formation has 1 item"]),
    ("topology[2].at", ["index 2", "topology has 2 items"]),
    ("gains[0]", ["gains is a mapping", "not a list"]),
    ("formation.shape", ["formation is a list", "not a mapping"]),
    ("name.first", ["name is a str", "not a mapping"]),
    ("faults[0].at", ["faults does not exist"]),
])
def test_set_path_errors_name_the_path_and_the_problem(path: str, words: list[str]) -> None:
    raw = yaml.safe_load((CONFIGS / "experiment1.yaml").read_text())
    before = copy.deepcopy(raw)
    with pytest.raises(MissionError) as info:
        campaign.set_path(raw, path, 1.0)
    assert info.value.path == path
    for w in words:
        assert w in info.value.message
    assert raw == before


_keys = st.text(alphabet="abcdefgh_", min_size=1, max_size=4)
_leaf = st.one_of(st.integers(), st.floats(allow_nan=False), st.text(max_size=3), st.none())
_docs = st.recursive(_leaf, lambda ch: st.dictionaries(_keys, ch, max_size=3), max_leaves=8)


@settings(max_examples=60, deadline=None)
@given(doc=st.dictionaries(_keys, _docs, max_size=4), path=st.lists(_keys, min_size=1, max_size=4),
       value=st.lists(st.integers(), max_size=3))
def test_set_then_get_returns_a_copy_of_the_value(doc: dict[str, Any], path: list[str],
                                                  value: list[int]) -> None:
    dotted = ".".join(path)
    # set_path may refuse only when a scalar or a list is in the way (a null becomes a mapping).
    node: Any = doc
    blocked = False
    for k in path[:-1]:
        child = node.get(k)
        if child is None:
            break
        if not isinstance(child, dict):
            blocked = True
            break
        node = child
    if blocked:
        with pytest.raises(MissionError):
            campaign.set_path(doc, dotted, value)
        return
    campaign.set_path(doc, dotted, value)
    got = campaign.get_path(doc, dotted)
    assert got == value
    assert got is not value  # a copy: later edits of the campaign value cannot leak in
    value.append(99)
    assert campaign.get_path(doc, dotted) != value


# -- expansion and labels -------------------------------------------------------------


def test_grid_times_cases_expands_in_order_with_readable_unique_labels(tmp_path: Path) -> None:
    camp = campaign.load_campaign(write_campaign(tmp_path, {
        "name": "t",
        "set": {"duration": 20},
        "grid": {"plant.localization_noise": [0.0, 0.005, 0.01], "seed": [1, 2]},
        "cases": [{"label": "ring", "set": {}},
                  {"label": "complete", "set": {"topology": [{"at": 0, "preset": "complete"}]}}],
    }))
    cases = campaign.expand(camp)
    assert len(cases) == 2 * 3 * 2
    assert [c.label for c in cases[:3]] == ["ring,localization_noise=0,seed=1",
                                            "ring,localization_noise=0,seed=2",
                                            "ring,localization_noise=0.005,seed=1"]
    assert cases[-1].label == "complete,localization_noise=0.01,seed=2"
    assert len({c.label for c in cases}) == len(cases)
    assert all(SAFE.match(c.label) for c in cases)
    assert camp.sweep == "plant.localization_noise"  # first non-seed grid key
    c = cases[-1]
    assert c.case == "complete"
    assert c.values == {"plant.localization_noise": 0.01, "seed": 2}
    assert [o.field for o in c.overrides] == ["set.duration", "cases[1].set.topology",
                                              "grid.plant.localization_noise[2]", "grid.seed[1]"]
    raw = campaign.case_mission(camp, c)
    assert raw["duration"] == 20
    assert raw["seed"] == 2
    assert raw["plant"] == {"localization_noise": 0.01}
    assert raw["topology"] == [{"at": 0, "preset": "complete"}]
    assert camp.base_raw["seed"] == 3
    assert "plant" not in camp.base_raw
    assert len(campaign.prepare(camp)) == 12


def test_short_names_fall_back_to_full_paths_on_collision() -> None:
    assert campaign.short_names(["network.loss", "seed", "formation[0].shape.spacing"]) == {
        "network.loss": "loss", "seed": "seed", "formation[0].shape.spacing": "shape.spacing"}
    assert campaign.short_names(["a.x", "b.x"]) == {"a.x": "a.x", "b.x": "b.x"}


def test_labels_of_list_items_read_as_paths() -> None:
    # Not links_0_.burst.p_gb: the index stays with its list's name.
    assert campaign.short_names(["network.links[0].burst.p_gb", "seed"]) == {
        "network.links[0].burst.p_gb": "links0.burst.p_gb", "seed": "seed"}
    assert campaign.short_names(["network.links[0].loss", "network.links[1].loss"]) == {
        "network.links[0].loss": "links0.loss", "network.links[1].loss": "links1.loss"}
    assert campaign.short_names(["a[0].x", "b[0].x"]) == {"a[0].x": "a0.x", "b[0].x": "b0.x"}


@settings(max_examples=80, deadline=None)
@given(value=st.one_of(st.floats(allow_nan=False), st.integers(), st.text(), st.booleans(),
                       st.lists(st.dictionaries(st.text(max_size=4), st.integers(), max_size=2), max_size=3)))
def test_labels_are_filesystem_safe_and_bounded(value: Any) -> None:
    label = campaign.safe_label(f"x={campaign.format_value(value)}")
    assert SAFE.match(label)
    assert label not in (".", "..")
    assert len(label) <= 80


def test_duplicate_grid_values_get_distinct_directories(tmp_path: Path) -> None:
    camp = campaign.load_campaign(write_campaign(tmp_path, {"grid": {"gains.observer": [0.6, 0.6]}}))
    assert [c.label for c in campaign.expand(camp)] == ["observer=0.6", "observer=0.6-2"]


# -- invalid campaigns fail before anything runs -----------------------------------------


@pytest.mark.parametrize(("body", "field"), [
    ({"grid": {"plant.localization_noise": [0.0, 0.01, -1.0]}}, "grid.plant.localization_noise[2]"),
    ({"grid": {"formation[3].shape.spacing": [0.3]}}, "grid.formation[3].shape.spacing"),
    ({"grid": {"gains.observer": [0.6], "seed": [1, "two"]}}, "grid.seed[1]"),
    ({"grid": {"gains.observer": 0.6}}, "grid.gains.observer"),
    ({"grid": {"gains..observer": [0.6]}}, "grid.gains..observer"),
    ({"cases": [{"label": "a", "set": {}}, {"label": "b", "set": {"plant.colour": "red"}}]},
     "cases[1].set.plant.colour"),
    ({"set": {"topology": [{"at": 0, "edges": [[0, 9]]}]}, "grid": {"seed": [1]}}, "set.topology"),
    ({"grid": {"seed": [1]}, "sweep": "network.loss"}, "sweep"),
    ({"grid": {"seed": [1]}, "jobs": 3}, "jobs"),
    ({"grid": {"seed": [1]}, "mode": "fast"}, "mode"),
    ({"base": "missing.yaml", "grid": {"seed": [1]}}, "base"),
    ({}, "grid"),
])
def test_invalid_campaign_exits_2_naming_the_field_before_any_run(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], fleet: Any, body: dict[str, Any],
        field: str) -> None:
    path = write_campaign(tmp_path, {"name": "bad", **body})
    out = tmp_path / "out"
    assert fleet(["campaign", str(path), "--out", str(out), "--jobs", "2"]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"fleet campaign: error: {field}:"), lines[0]
    assert "Traceback" not in err
    assert not out.exists()  # nothing ran, nothing was written


def test_a_mission_error_is_pinned_on_the_override_it_concerns(tmp_path: Path) -> None:
    # duration 0.4 is fine alone, and so is sample_time 0.5; together they are not.
    camp = campaign.load_campaign(write_campaign(tmp_path, {
        "cases": [{"label": "long-tick", "set": {"sample_time": 0.5}}],
        "grid": {"duration": [10, 0.4]},
    }))
    with pytest.raises(MissionError) as info:
        campaign.prepare(camp)
    assert info.value.path == "grid.duration[1]"  # the mission blames duration, a grid value
    assert "must be at least one sample_time" in info.value.message


def test_a_mission_error_no_override_explains_is_prefixed_with_the_case(tmp_path: Path) -> None:
    camp = campaign.load_campaign(write_campaign(tmp_path, {"grid": {"robots.count": [4, 5]}}))
    with pytest.raises(MissionError) as info:
        campaign.prepare(camp)
    assert info.value.path == ""
    assert info.value.message.startswith("case count=5: robots.initial: expected a list of 5 positions")


def test_bad_jobs_is_invalid(tmp_path: Path, fleet: Any, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_campaign(tmp_path, {"grid": {"seed": [1]}})
    assert fleet(["campaign", str(path), "--out", str(tmp_path / "o"), "--jobs", "0"]) == 2
    assert "--jobs" in capsys.readouterr().err


# -- the shipped campaigns ------------------------------------------------------------


@pytest.mark.parametrize(("name", "count", "sweep", "references"), [
    ("loss", 50, "network.loss", 10),          # a twin and a no-comm run per seed
    ("loss_noisy", 50, "network.loss", 10),
    ("delay", 28, "network.delay.mean", 4),
    ("burst", 30, "case", 10),
    ("switching", 5, "case", 0),
    ("crash", 12, "case", 12),                 # the no-faults case is its own twin (faults: [] is the default)
    ("blocked", 10, "network.loss", 10),       # the loss 1.0 cases are their own no-comm
    ("blocked_unequal", 12, "network.loss", 15),
    ("blocked_unequal_network", 24, "case", 27),
    ("regimes_blocked", 36, "case", 72),
    ("experiment1_unicycle", 6, "case", 0),
    ("deviations", 90, "case", 150),
    ("deviations_network", 33, "case", 39),
    ("deviations_unicycle", 12, "case", 20),
])
def test_shipped_campaigns_expand_and_validate(name: str, count: int, sweep: str, references: int) -> None:
    camp = campaign.load_campaign(CAMPAIGNS / f"{name}.yaml")
    base = "experiment1_unicycle.yaml" if name.endswith("unicycle") else "experiment1.yaml"
    assert camp.base == (CONFIGS / base).resolve()
    assert camp.sweep == sweep
    prepared = campaign.prepare(camp)
    assert len(prepared) == count
    assert len({c.label for c, _ in prepared}) == count
    refs = campaign.prepare_references(camp, prepared)
    assert len(refs.runs) == references
    assert len({c.label for c, _ in refs.runs}) == references
    for case, _ in prepared:  # every case has every reference
        assert set(refs.label_of[case.index]) == {r.label for r in camp.references}
    if references:
        assert [r.label for r in camp.references][:2] == ["twin", "no-comm"]


def test_switching_schedules_alternate_at_their_period() -> None:
    from robots.mission import parse

    camp = campaign.load_campaign(CAMPAIGNS / "switching.yaml")
    periods = {"every-10s": 10.0, "every-3s": 3.0, "every-0.9s": 0.9, "every-tick": 0.3}
    for case, raw in campaign.prepare(camp):
        schedule = parse(raw).topology
        if case.label not in periods:
            assert len(schedule.graphs) == 2
            continue
        p = periods[case.label]
        assert list(schedule.times) == pytest.approx([k * p for k in range(len(schedule.times))])
        assert schedule.times[-1] <= raw["duration"] < schedule.times[-1] + p
        assert [g.name for g in schedule.graphs] == ["ring" if k % 2 == 0 else "reverse_ring"
                                                     for k in range(len(schedule.graphs))]


def test_burst_cases_have_the_stated_stationary_loss_and_burst_length() -> None:
    camp = campaign.load_campaign(CAMPAIGNS / "burst.yaml")
    for spec in camp.cases:
        if not spec.label.startswith("burst"):
            continue
        ge = dict(o for o in ((ov.path, ov.value) for ov in spec.overrides))["network.burst"]
        loss = float(spec.label.split("-")[1])
        assert ge["p_gb"] / (ge["p_gb"] + ge["p_bg"]) == pytest.approx(loss, rel=1e-5)
        assert 1.0 / ge["p_bg"] == pytest.approx(5.0)


# -- tables from summaries ------------------------------------------------------------


def _summary(settled: float, conv: list[float | None], network: dict[str, Any] | None = None) -> dict[str, Any]:
    names = ("centroid_error", "formation_error", "estimation_error")
    s: dict[str, Any] = {
        "errors": {n: {"settled_max": settled * (k + 1), "peak": 1.0 + k, "time_below_1cm": conv[k]}
                   for k, n in enumerate(names)},
        "inputs": {"peak": 0.4},
    }
    if network is not None:
        s["network"] = network
    return s


def test_summary_metrics_reads_the_network_section_defensively() -> None:
    app = FormationApp().summary_metrics
    m = campaign.summary_metrics(_summary(0.01, [3.0, 9.0, 6.0], {
        "offered": 100, "delivered": 70, "dropped": {"loss": 20, "burst": 7, "partition": 3},
        "duplicated": 0, "delayed": 5, "configured_loss": 0.3, "measured_loss": 0.3}), app_metrics=app)
    assert m["formation_error.settled_max"] == 0.02
    assert m["estimation_error.peak"] == 3.0
    assert "convergence_time" not in m  # the time to stay below 1 cm is not a headline
    assert m["input_peak"] == 0.4
    assert (m["net.offered"], m["net.dropped"], m["net.measured_loss"]) == (100, 30, 0.3)
    m = campaign.summary_metrics(_summary(0.01, [3.0, None, 6.0]), app_metrics=app)
    assert (m["net.offered"], m["net.dropped"], m["net.measured_loss"]) == (0, 0, None)
    m = campaign.summary_metrics(_summary(0.01, [1.0, 2.0, 3.0], {"offered": None, "dropped": None}),
                                 app_metrics=app)
    assert (m["net.offered"], m["net.dropped"]) == (0, 0)


def test_the_runtime_names_no_application_metric() -> None:
    """Without the application's declaration the table holds only the runtime's (network)
    columns: the runtime knows no formation field by name."""
    summary = _summary(0.01, [3.0, 9.0, 6.0], {"offered": 10, "dropped": {"loss": 1}})
    summary["recovery"] = [{"recovery_time": 4.0}]
    m = campaign.summary_metrics(summary)
    assert all(k.startswith("net.") for k in m), sorted(m)
    m = campaign.summary_metrics(summary, app_metrics=FormationApp().summary_metrics)
    assert (m["recovery_time"], m["centroid_error.settled_max"]) == (4.0, 0.01)
    assert list(m).index("input_peak") < list(m).index("net.offered")  # the app's columns first


def test_aggregate_over_seeds_skips_failed_runs_and_undefined_values() -> None:
    rows = [
        {"series": "", "sweep_value": 0.1, "status": "ok", "x": 1.0, "return_time": 10.0},
        {"series": "", "sweep_value": 0.1, "status": "ok", "x": 3.0, "return_time": None},
        {"series": "", "sweep_value": 0.1, "status": "failed", "x": None, "return_time": None},
        {"series": "", "sweep_value": 0.2, "status": "ok", "x": 5.0, "return_time": 20.0},
    ]
    g = campaign.aggregate(rows, ["x", "return_time"])
    assert [(x["sweep_value"], x["runs"], x["ok"]) for x in g] == [(0.1, 3, 2), (0.2, 1, 1)]
    assert g[0]["stats"]["x"] == (2.0, 1.0, 3.0, 2)
    assert g[0]["stats"]["return_time"] == (10.0, 10.0, 10.0, 1)


# -- real campaigns ----------------------------------------------------------------------


def test_small_campaign_writes_runs_tables_and_figures(tmp_path: Path, fleet: Any, with_plots: None,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    path = write_campaign(tmp_path, {
        "name": "noise",
        "set": {"duration": 30},  # long enough for the noise-free runs to converge
        "grid": {"plant.localization_noise": [0.0, 0.003], "seed": [1, 2]},
    })
    out = tmp_path / "out"
    assert fleet(["campaign", str(path), "--out", str(out), "--jobs", "2", "--no-progress"]) == 0
    stdout = capsys.readouterr().out
    assert "noise: 4 cases (4 ok, 0 failed)" in stdout
    root = out / "noise"
    labels = ["localization_noise=0,seed=1", "localization_noise=0,seed=2",
              "localization_noise=0.003,seed=1", "localization_noise=0.003,seed=2"]
    for label in labels:
        for f in ("mission.yaml", "run.mcap", "summary.json"):
            assert (root / label / f).is_file(), (label, f)
    rows = read_csv(root / "results.csv")
    assert [r["label"] for r in rows] == labels
    for r in rows:
        run = root / r["label"]
        mission = yaml.safe_load((run / "mission.yaml").read_text())
        assert mission["seed"] == int(r["seed"])
        assert mission["plant"]["localization_noise"] == float(r["plant.localization_noise"])
        assert mission["duration"] == 30
        s = json.loads((run / "summary.json").read_text())
        assert r["status"] == "ok"
        assert r["error"] == ""
        for name, stats in s["errors"].items():
            assert float(r[f"{name}.settled_max"]) == stats["settled_max"]
            assert float(r[f"{name}.peak"]) == stats["peak"]
        assert "convergence_time" not in r
        assert float(r["input_peak"]) == s["inputs"]["peak"]
        net = s.get("network") or {}
        assert int(r["net.offered"]) == int(net.get("offered") or 0)
    # A case records the documented JSON channels but not the 3D scene (docs/campaigns.md).
    from mcap.reader import make_reader

    with open(root / labels[0] / "run.mcap", "rb") as f:
        summary_ = make_reader(f).get_summary()
    assert summary_ is not None
    topics = {c.topic for c in summary_.channels.values()}
    assert {"/fleet/topology", "/robot/0/state"} <= topics, sorted(topics)
    assert not [t for t in topics if t.startswith("/scene/") or t == "/tf"], sorted(topics)
    # The overrides reached the simulation: without noise the seed changes nothing,
    # with noise each seed draws its own measurements.
    est = [float(r["estimation_error.settled_max"]) for r in rows]
    assert est[0] == est[1]
    assert est[2] != est[3]

    md = (root / "results.md").read_text()
    assert len(table_rows(md)) == 4
    assert all(label in md for label in labels)
    summary = table_rows((root / "summary.md").read_text())
    assert [r[0] for r in summary] == ["0", "0.003"]
    assert all(r[1] == "2/2" for r in summary)
    header = [ln for ln in (root / "summary.md").read_text().splitlines() if ln.startswith("|")][0]
    col = [c.strip() for c in header.strip("|").split("|")].index("estimation_error.settled_max")
    lo, hi = sorted(est[2:])
    assert summary[1][col] == f"{(lo + hi) / 2:.4g} [{lo:.4g}, {hi:.4g}]"
    assert summary[0][col] == f"{est[0]:.4g}"
    figs = sorted(p.name for p in (root / "figures").glob("*.png"))
    assert figs == ["centroid_error.png", "estimation_error.png", "formation_error.png"]
    assert all((root / "figures" / f).stat().st_size > 10_000 for f in figs)


def test_failed_and_crashed_cases_are_recorded_and_the_others_run(
        tmp_path: Path, fleet: Any, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.delattr(FormationApp, "plot_campaign", raising=False)  # an app that draws no campaign figures
    monkeypatch.setattr(FormationApp, "capabilities", FormationApp.capabilities - {"plot_campaign"})
    path = write_campaign(tmp_path, {
        "name": "faulty",
        "set": {"app": f"{__name__}:FailingApp"},
        "grid": {"seed": [3, 13, 14, 4]},
    })
    out = tmp_path / "out"
    assert fleet(["campaign", str(path), "--out", str(out), "--jobs", "2", "--no-progress"]) == 1
    captured = capsys.readouterr()
    assert "faulty: 4 cases (2 ok, 2 failed)" in captured.out
    assert "no plot_campaign" in captured.out
    rows = {r["seed"]: r for r in read_csv(out / "faulty" / "results.csv")}
    assert rows["3"]["status"] == rows["4"]["status"] == "ok"
    assert float(rows["3"]["estimation_error.settled_max"]) > 0
    assert rows["13"]["status"] == "failed"
    assert rows["13"]["error"] == "RuntimeError: robot program refused seed 13"
    assert rows["13"]["estimation_error.settled_max"] == ""
    assert "Traceback" in (out / "faulty" / "seed=13" / "error.txt").read_text()
    assert rows["14"]["status"] == "failed"
    assert "worker process died" in rows["14"]["error"]
    md = (out / "faulty" / "results.md").read_text()
    assert "## Failed cases" in md
    assert "refused seed 13" in md
    assert not (out / "faulty" / "figures").exists()


@pytest.mark.processes
def test_run_mode_runs_real_processes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_campaign(tmp_path, {"name": "real", "mode": "run", "speed": 15, "grid": {"seed": [5]}})
    res = campaign.run_campaign(campaign.CampaignConfig(path, out=tmp_path / "out", progress=False))
    assert res.exit_code == 0, [o.error for o in res.outcomes]
    run = tmp_path / "out" / "real" / "seed=5"
    s = json.loads((run / "summary.json").read_text())
    assert s["mode"] == "run"
    assert s["speed"] == 15
    assert yaml.safe_load((tmp_path / "out" / "real" / "missions" / "seed=5.yaml").read_text())["seed"] == 5
    row = read_csv(tmp_path / "out" / "real" / "results.csv")[0]
    assert float(row["formation_error.settled_max"]) == s["errors"]["formation_error"]["settled_max"]


# -- paired metrics against references ------------------------------------------------


def test_paired_metrics_of_a_series_against_itself_are_exactly_zero() -> None:
    from robots.paired import paired_metrics

    t = np.arange(200) * 0.3
    y = np.abs(np.sin(t)) + 0.3 * np.exp(-t / 7.0)
    assert paired_metrics(t, y, t, y, 0.0) == {"excess_ise": 0.0, "peak_excess": 0.0, "return_time": 0.0}


def test_paired_metrics_measure_excess_peak_and_return() -> None:
    from robots.paired import paired_metrics

    t = np.arange(11) * 0.5                       # 0 .. 5 s
    ref = np.full(11, 0.1)
    y = ref.copy()
    y[2:5] = [0.3, 0.5, 0.2]                       # out of the 5 cm margin from 1.0 s to 2.0 s
    m = paired_metrics(t, y, t, ref, 0.05)
    assert m["excess_ise"] == pytest.approx(0.5 * ((0.09 - 0.01) + (0.25 - 0.01) + (0.04 - 0.01)))
    assert m["peak_excess"] == pytest.approx(0.4)
    assert m["return_time"] == pytest.approx(1.5)  # back within the margin at 2.5 s
    y[-1] = 0.2                                     # not back by the end
    assert paired_metrics(t, y, t, ref, 0.05)["return_time"] is None
    better = paired_metrics(t, ref * 0.5, t, ref, 0.05)  # the run does better: negative excess
    assert better["excess_ise"] < 0
    assert better["peak_excess"] == pytest.approx(-0.05)
    # Only the common ticks count: a reference recorded for longer is cut to the run.
    t2 = np.arange(21) * 0.5
    assert paired_metrics(t, ref, t2, np.full(21, 0.1), 0.05)["excess_ise"] == 0.0
    with pytest.raises(ValueError, match="tick"):
        paired_metrics(t, y, t + 0.1, ref, 0.05)


def test_campaign_pairs_each_case_with_its_references(tmp_path: Path, fleet: Any, with_plots: None,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    block = [{"at": 3, "kind": "block", "robot": 1, "duration": 4}]
    path = write_campaign(tmp_path, {
        "name": "paired",
        "grid": {"faults": [[], block], "seed": [1, 2]},
        "references": {"twin": {"faults": []}, "no-comm": {"network.loss": 1.0}},
        "margin": 0.02,
    })
    out = tmp_path / "out"
    assert fleet(["campaign", str(path), "--out", str(out), "--jobs", "2", "--no-progress"]) == 0
    root = out / "paired"
    rows = read_csv(root / "results.csv")
    assert len(rows) == 4  # references are not rows
    # The no-fault cases are their own twins: not run again, and paired with themselves.
    refs = sorted(p.name for p in (root / "references").iterdir())
    assert len(refs) == 4, refs
    assert all(r.startswith("no-comm-") for r in refs), refs
    for r in rows:
        assert r["twin.status"] == r["no-comm.status"] == "ok"
        ref_mission = yaml.safe_load((root / r["no-comm.run"] / "mission.yaml").read_text())
        assert ref_mission["network"]["loss"] == 1.0
        assert ref_mission["seed"] == int(r["seed"])
        twin = yaml.safe_load((root / r["twin.run"] / "mission.yaml").read_text())
        assert twin["faults"] == []
        assert twin["seed"] == int(r["seed"])
        faulted = r["faults"] != "[]"
        for err in ("centroid_error", "formation_error"):
            excess = float(r[f"twin.{err}.excess_ise"])
            if not faulted:
                assert r["twin.run"] == r["label"]
                assert excess == 0.0
                assert float(r[f"twin.{err}.peak_excess"]) == 0.0
                assert float(r[f"twin.{err}.return_time"]) == 0.0
            else:
                assert excess > 0.0  # a blocked robot costs tracking accuracy
        if faulted:
            assert float(r["twin.formation_error.peak_excess"]) > 0.02
    # Each paired value equals the application's comparison of the two run directories.
    app = FormationApp()
    r = rows[-1]
    direct = app.compare_runs(root / r["label"], root / r["no-comm.run"], 0.02)
    for k, v in direct.items():
        cell = r[f"no-comm.{k}"]
        assert (cell == "" and v is None) or float(cell) == v
    figs = sorted(p.name for p in (root / "figures").glob("paired_*.png"))
    assert figs == ["paired_centroid_error.png", "paired_formation_error.png"]
    assert "## Reference runs" in (root / "results.md").read_text()


def test_compare_runs_of_a_run_against_itself_is_exactly_zero(tmp_path: Path) -> None:
    from robots.mission import parse
    from runtime.sim import simulate

    raw = yaml.safe_load(QUICK.read_text())
    raw["plant"] = {"model": "single_integrator", "velocity_noise": 0.01}
    simulate(FormationApp(), parse(raw), tmp_path / "run", progress=False)
    m = FormationApp().compare_runs(tmp_path / "run", tmp_path / "run")
    assert len(m) == 6, m
    assert all(v == 0.0 for v in m.values()), m


def test_a_bad_reference_override_names_the_campaign_field(tmp_path: Path, fleet: Any,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    path = write_campaign(tmp_path, {"name": "badref", "grid": {"seed": [1]},
                                     "references": {"no-comm": {"network.loss": 1.5}}})
    assert fleet(["campaign", str(path), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "references.no-comm.network.loss" in err[0]
    path = write_campaign(tmp_path, {"name": "badref", "grid": {"seed": [1]}, "references": {"a b": {}}})
    assert fleet(["campaign", str(path), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    assert "references.a b" in capsys.readouterr().err


def test_shipped_unequal_gain_campaign_shows_a_benefit_of_communication(tmp_path: Path) -> None:
    """configs/campaigns/blocked_unequal.yaml: with k_1c < k_2c and a blocked robot, the
    links lower the formation error by more than the spread over seeds (docs/faults.md)."""
    # The shipped file, with the two loss values this test reads (0.3 and 0.6 lie between).
    shipped = yaml.safe_load((CAMPAIGNS / "blocked_unequal.yaml").read_text())
    assert shipped["grid"]["network.loss"] == [0.0, 0.3, 0.6, 0.9]
    body = {**shipped, "base": str((CAMPAIGNS / shipped["base"]).resolve()),
            "grid": {**shipped["grid"], "network.loss": [0.0, 0.9]}}
    path = tmp_path / "blocked_unequal.yaml"
    path.write_text(yaml.safe_dump(body, sort_keys=False))
    res = campaign.run_campaign(campaign.CampaignConfig(path, out=tmp_path / "out", jobs=2, progress=False))
    assert res.exit_code == 0, [o.error for o in res.failed]
    root = tmp_path / "out" / "blocked_unequal"
    rows = read_csv(root / "results.csv")
    assert {r["seed"] for r in rows} == {"1", "2", "3"}

    def excess(loss: str, ref: str, err: str = "formation_error") -> np.ndarray:
        return np.array([float(r[f"{ref}.{err}.excess_ise"]) for r in rows if r["network.loss"] == loss])

    # Against no communication the perfect network saves integrated squared formation error
    # (a negative excess) for every seed, by far more than the seeds differ.
    benefit = -excess("0.0", "no-comm")
    assert len(benefit) == 3
    assert benefit.min() > 0.0
    assert benefit.mean() > 3.0 * (benefit.max() - benefit.min()), benefit
    # The faulted fleet sits between its references: worse than the twin, better than alone.
    assert excess("0.0", "twin").min() > 0.0
    # The peak formation error: every seed with links below every seed without.
    linked = [float(r["formation_error.peak"]) for r in rows if r["network.loss"] == "0.0"]
    alone = [json.loads((root / r["no-comm.run"] / "summary.json").read_text())["errors"]
             ["formation_error"]["peak"] for r in rows if r["network.loss"] == "0.0"]
    assert max(linked) < 0.85 * min(alone), (linked, alone)
    # Losing 90 % of the messages keeps less of the benefit.
    assert -excess("0.9", "no-comm").mean() < 0.75 * benefit.mean()


def test_a_failed_reference_fails_the_campaign_and_leaves_its_cells_empty(
        tmp_path: Path, fleet: Any, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_campaign(tmp_path, {
        "name": "badrun", "set": {"app": f"{__name__}:FailingApp"}, "grid": {"seed": [3]},
        "references": {"twin": {}, "broken": {"seed": 13}},
    })
    out = tmp_path / "out"
    assert fleet(["campaign", str(path), "--out", str(out), "--jobs", "1", "--no-progress"]) == 1
    stdout = capsys.readouterr().out
    assert "badrun: 1 cases (1 ok, 0 failed)" in stdout
    assert "references: twin, broken; 1 further runs (0 ok, 1 failed)" in stdout
    row = read_csv(out / "badrun" / "results.csv")[0]
    assert row["status"] == "ok"
    assert row["twin.status"] == "ok"
    assert float(row["twin.formation_error.excess_ise"]) == 0.0  # its own twin
    assert row["broken.status"] == "failed"
    assert row.get("broken.formation_error.excess_ise", "") == ""
    md = (out / "badrun" / "results.md").read_text()
    assert "## Failed cases" in md
    assert "refused seed 13" in md


def test_shipped_deviation_campaign_isolates_the_benefit_of_communication(tmp_path: Path) -> None:
    """configs/campaigns/deviations.yaml, its slipping robot with k_1c = 0.1 < k_2c = 1.0 and
    k_o = 2, three seeds: what the slip costs with links (the excess over the twin) is lower
    than what it costs without (ISE(no-comm) - ISE(no-comm-twin)), by more than the seeds
    differ; with the paper's equal gains the same links make it cost more (docs/faults.md)."""
    shipped = yaml.safe_load((CAMPAIGNS / "deviations.yaml").read_text())
    keep = {"slip-unsat-0.1-1.0", "slip-unsat-0.5-0.5"}
    body = {**shipped, "base": str((CAMPAIGNS / shipped["base"]).resolve()), "name": "dev",
            "grid": {"seed": [1, 2, 3]}, "set": {**shipped["set"], "gains.observer": 2.0},
            "cases": [c for c in shipped["cases"] if c["label"] in keep]}
    assert len(body["cases"]) == 2
    path = tmp_path / "dev.yaml"
    path.write_text(yaml.safe_dump(body, sort_keys=False))
    res = campaign.run_campaign(campaign.CampaignConfig(path, out=tmp_path, jobs=2, progress=False))
    assert res.exit_code == 0, [o.error for o in res.failed]
    rows = read_csv(tmp_path / "dev" / "results.csv")

    def benefit(case: str) -> np.ndarray:
        out = []
        for r in rows:
            if r["case"] != case:
                continue
            with_links = float(r["twin.formation_error.excess_ise"])
            without = (float(r["no-comm-twin.formation_error.excess_ise"])
                       - float(r["no-comm.formation_error.excess_ise"]))
            assert with_links > 0.0  # the slip costs something either way
            assert without > 0.0
            out.append(without - with_links)
        return np.array(out)

    helps = benefit("slip-unsat-0.1-1.0")
    assert len(helps) == 3
    assert helps.min() > 0.0
    assert helps.mean() > 3.0 * (helps.max() - helps.min()), helps
    hurts = benefit("slip-unsat-0.5-0.5")
    assert hurts.max() < 0.0
    assert -hurts.mean() > 3.0 * (hurts.max() - hurts.min()), hurts
    # tools/deviation_costs.py (the tables of docs/faults.md) reads the same numbers.
    from tools.deviation_costs import HEADERS, costs

    groups = costs(tmp_path / "dev" / "results.csv", ["case"])
    assert np.allclose(sorted(groups[("slip-unsat-0.1-1.0",)][HEADERS[2]]), sorted(helps))
    assert np.allclose(sorted(groups[("slip-unsat-0.5-0.5",)][HEADERS[2]]), sorted(hurts))
    # The deviation's peak over its twin is lower with links where they help.
    assert max(groups[("slip-unsat-0.1-1.0",)][HEADERS[4]]) < min(groups[("slip-unsat-0.1-1.0",)][HEADERS[5]])
