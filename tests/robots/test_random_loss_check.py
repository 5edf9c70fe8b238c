"""fleet check says where random loss makes the graph used at each tick change (outside section 6)."""

from __future__ import annotations

from typing import Any

import pytest
import yaml

from robots.checks import check
from robots.mission import parse
from tests.conftest import CONFIGS


def experiment1(**over: Any) -> dict[str, Any]:
    raw = yaml.safe_load((CONFIGS / "experiment1.yaml").read_text())
    raw.update(over)
    return raw


def lines(raw: dict[str, Any]) -> tuple[list[str], list[str]]:
    rep = check(parse(raw))
    return [ln for ln in rep.lines if "random message loss" in ln], rep.warnings


@pytest.mark.parametrize(("network", "expect"), [
    ({"loss": 0.3}, "network: loss 0.3 on every link"),
    ({"burst": {"p_gb": 0.05, "p_bg": 0.2}}, "network: burst loss (mean 0.2) on every link"),
    ({"links": [{"edges": [[0, 1]], "window": [10, 20], "loss": 0.2}]},
     "network.links[0]: loss 0.2 on 1 link(s), 10-20 s"),
])
def test_random_loss_is_information_outside_section_6(network: dict, expect: str) -> None:
    said, warnings = lines(experiment1(network=network))
    assert len(said) == 1, said
    assert said[0].startswith("information: random message loss")
    assert expect in said[0]
    assert "outside the paper's section 6" in said[0]
    assert "unbalanced" in said[0]
    assert not any("random message loss" in w for w in warnings)  # information, not a warning


@pytest.mark.parametrize("network", [None, {"loss": 1.0}, {"delay": {"mean": 0.3}},
                                     {"partitions": [{"window": [10, 20], "groups": [[2], [0, 1, 3, 4]]}]}])
def test_no_random_loss_no_line(network: dict | None) -> None:
    raw = experiment1() if network is None else experiment1(network=network)
    said, _ = lines(raw)
    assert said == []


def test_the_shipped_loss_campaign_base_is_flagged() -> None:
    from runtime import campaign as cp

    camp = cp.load_campaign(CONFIGS / "campaigns" / "loss.yaml")
    flagged = {case.label: bool(lines(raw)[0]) for case, raw in cp.prepare(camp)}
    assert any(flagged.values())
    assert not all(flagged.values())
