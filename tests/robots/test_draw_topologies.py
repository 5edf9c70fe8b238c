"""tools/draw_topologies.py: the paper's Fig. 2 and 7 from a mission's schedule."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from tests.conftest import CONFIGS
from tools.draw_topologies import distinct_graphs, draw


def test_experiment1_has_the_ring_then_the_reverse_ring(tmp_path: Path) -> None:
    name, groups = distinct_graphs(CONFIGS / "experiment1.yaml")
    assert name == "experiment1"
    assert [spans for spans, _ in groups] == [[(0.0, 57.0)], [(57.0, 170.0)]]
    ring, reverse = (g.edges for _, g in groups)
    assert ring == frozenset({(0, 1), (1, 2), (2, 3), (3, 4), (4, 0)})
    assert reverse == frozenset((i, j) for j, i in ring)
    out = draw(CONFIGS / "experiment1.yaml", tmp_path / "g.png")
    assert out.read_bytes().startswith(b"\x89PNG")


def test_a_cycle_draws_each_distinct_graph_once(tmp_path: Path) -> None:
    raw = yaml.safe_load((CONFIGS / "experiment1.yaml").read_text())
    raw["topology"] = {"cycle": [{"preset": "ring"}, {"preset": "reverse_ring"}], "every": 10}
    path = tmp_path / "cyc.yaml"
    path.write_text(yaml.safe_dump(raw))
    _, groups = distinct_graphs(path)
    assert len(groups) == 2
    assert sum(len(spans) for spans, _ in groups) == 17


def test_a_proximity_topology_is_refused(tmp_path: Path) -> None:
    raw = yaml.safe_load((CONFIGS / "experiment1.yaml").read_text())
    raw["topology"] = [{"at": 0, "proximity": {"range": 1.0}}]
    path = tmp_path / "prox.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(SystemExit, match="proximity"):
        distinct_graphs(path)
