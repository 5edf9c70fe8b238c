"""Campaign metrics the campaign file chooses: thresholds, time windows, faulted links."""

from __future__ import annotations

import copy
import csv
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from runtime import campaign, cli
from runtime.runs import load_run
from tests.conftest import CONFIGS

QUICK = CONFIGS / "quick.yaml"
# Burst loss on two links of the ring only (the others are perfect).
FAULTED = {"network.links": [{"edges": [[0, 1], [1, 2]], "burst": {"p_gb": 0.2, "p_bg": 0.2}}]}


def _write(tmp_path: Path, body: dict[str, Any]) -> Path:
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump({"base": str(QUICK), **body}, sort_keys=False))
    return p


def _csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def result(tmp_path_factory: pytest.TempPathFactory) -> campaign.CampaignResult:
    tmp = tmp_path_factory.mktemp("metrics")
    path = _write(tmp, {
        "name": "m", "set": FAULTED, "grid": {"seed": [1, 2]},
        "metrics": {"converged_below": 0.2, "windows": {"late": [9, 15], "early": [0, 3]},
                    "errors": ["formation_error", "centroid_error"], "links": "faulted"},
    })
    return campaign.run_campaign(campaign.CampaignConfig(path, out=tmp / "out", jobs=2, progress=False))


def test_loss_is_reported_on_the_faulted_links(result: campaign.CampaignResult) -> None:
    assert result.exit_code == 0
    rows = _csv(result.out_dir / "results.csv")
    assert len(rows) == 2
    for r in rows:
        summary = json.loads((result.out_dir / r["label"] / "summary.json").read_text())
        links = summary["network"]["links"]
        assert r["net.links"] == "0->1 1->2"
        # Pooled over the two faulted links by the messages they carried.
        lost = sum(links[k]["measured_loss"] * links[k]["offered"] for k in ("0->1", "1->2"))
        carried = sum(links[k]["offered"] for k in ("0->1", "1->2"))
        assert float(r["net.links_loss"]) == pytest.approx(lost / carried)
        assert float(r["net.links_configured_loss"]) == pytest.approx(0.5)  # p_gb / (p_gb + p_bg)
        # The fleet-wide figure dilutes it over the perfect links: a different number.
        assert float(r["net.measured_loss"]) < 0.75 * float(r["net.links_loss"])


def test_chosen_thresholds_and_windows_are_columns(result: campaign.CampaignResult) -> None:
    rows = _csv(result.out_dir / "results.csv")
    assert "estimation_error.late.peak" not in rows[0]  # only the errors asked for
    for r in rows:
        m = load_run(result.out_dir / r["label"]).channel("/fleet/metrics")
        t, y = m["t"], m["formation_error"]
        late = (t >= 9 - 1e-9) & (t <= 15 + 1e-9)
        assert float(r["formation_error.late.peak"]) == pytest.approx(y[late].max())
        assert float(r["formation_error.late.mean"]) == pytest.approx(y[late].mean())
        assert float(r["formation_error.late.final"]) == pytest.approx(y[late][-1])
        early = t <= 3 + 1e-9
        assert float(r["centroid_error.early.peak"]) == pytest.approx(m["centroid_error"][early].max())
        above = np.flatnonzero(y >= 0.2)
        expected = "" if above.size and above[-1] == t.size - 1 else repr(float(t[above[-1] + 1] if above.size else t[0]))
        assert r["formation_error.converged_at"] == expected
    md = (result.out_dir / "summary.md").read_text()
    assert "formation_error.late.peak" in md
    assert "net.links_loss" in md


def test_a_threshold_never_reached_is_empty_not_zero(tmp_path: Path) -> None:
    path = _write(tmp_path, {"name": "n", "grid": {"seed": [1]}, "metrics": {"converged_below": 1e-6}})
    res = campaign.run_campaign(campaign.CampaignConfig(path, out=tmp_path / "out", jobs=1, progress=False))
    (row,) = _csv(res.out_dir / "results.csv")
    assert row["formation_error.converged_at"] == ""
    assert row["net.links"] == ""  # no faulted link: nothing measured, nothing made up
    assert row["net.links_loss"] == ""


@pytest.mark.parametrize(("metrics", "field"), [
    ({"converged_below": -1}, "metrics.converged_below"),
    ({"windows": {"w": [5, 2]}}, "metrics.windows.w"),
    ({"windows": {"w": "late"}}, "metrics.windows.w"),
    ({"errors": ["speed"]}, "metrics.errors[0]"),
    ({"links": "some"}, "metrics.links"),
    ({"links": ["0-1"]}, "metrics.links[0]"),
    ({"treshold": 0.1}, "metrics.treshold"),
])
def test_bad_metrics_exit_2_naming_the_field(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                             metrics: dict[str, Any], field: str) -> None:
    path = _write(tmp_path, {"name": "bad", "grid": {"seed": [1]}, "metrics": metrics})
    assert cli.main(["campaign", str(path), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"fleet campaign: error: {field}:"), lines[0]
    assert not (tmp_path / "out").exists()


def test_named_links_select_their_loss() -> None:
    net = {"links": {
        "0->1": {"offered": 100.0, "measured_partition": 0.0, "measured_loss": 0.5, "expected_loss": 0.5},
        "1->2": {"offered": 100.0, "measured_partition": 0.5, "measured_loss": 0.2, "expected_loss": 0.0,
                 "expected_partition": 0.5},
        "2->0": {"offered": 100.0, "measured_partition": 0.0, "measured_loss": 0.0, "expected_loss": 0.0},
    }}
    assert campaign.link_loss(net, ("0->1",)) == (["0->1"], 0.5, 0.5)
    names, loss, _ = campaign.link_loss(net, "faulted")
    assert names == ["0->1", "1->2"]
    assert loss == pytest.approx((50 + 0.2 * 50) / 150)  # 1->2 carried half its messages
    names, loss, _ = campaign.link_loss(net, "all")
    assert loss == pytest.approx((50 + 10) / 250)
    assert campaign.link_loss({}, "faulted") == ([], None, None)


def test_a_unicycle_campaign_table_counts_the_contacts(tmp_path: Path) -> None:
    # No metrics: section: the contacts are columns of every unicycle run all the same.
    u = yaml.safe_load((CONFIGS / "experiment1_unicycle.yaml").read_text())
    wall = copy.deepcopy(u["centroid"]["path"])  # the U moved 3 m east: through the x = 4.2 wall, no avoidance
    for piece in wall:
        for key in ("from", "to", "center"):
            if key in piece:
                piece[key] = [piece[key][0] + 3.0, piece[key][1]]
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump({
        "name": "u", "base": str(CONFIGS / "experiment1_unicycle.yaml"), "sweep": "case",
        "set": {"duration": 15, "record.estimates": "none"},
        "cases": [{"label": "clear", "set": {}},
                  {"label": "wall", "set": {"centroid.path": wall, "plant.avoidance": False}}],
    }, sort_keys=False))
    res = campaign.run_campaign(campaign.CampaignConfig(path, out=tmp_path / "out", jobs=2, progress=False))
    assert res.exit_code == 0
    rows = {r["label"]: r for r in _csv(res.out_dir / "results.csv")}
    for label, r in rows.items():
        c = json.loads((res.out_dir / label / "summary.json").read_text())["contacts"]
        assert c["known"]
        for k in ("events", "wall_ticks", "robot_ticks"):
            assert r[f"contacts.{k}"] == str(c[k])
    assert rows["clear"]["contacts.events"] == "0"
    assert int(rows["wall"]["contacts.events"]) > 0
    assert int(rows["wall"]["contacts.wall_ticks"]) > 0
    md = (res.out_dir / "summary.md").read_text()
    assert "contacts.events" in md
    assert "contacts.wall_ticks" in (res.out_dir / "results.md").read_text()


def test_point_robots_have_no_contact_columns(result: campaign.CampaignResult) -> None:
    assert not any(k.startswith("contacts.") for k in _csv(result.out_dir / "results.csv")[0])
