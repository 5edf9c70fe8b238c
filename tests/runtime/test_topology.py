import pytest

from runtime.errors import MissionError
from runtime.fields import parse_schedule
from runtime.topology import PRESETS, Graph, preset_edges


@pytest.mark.parametrize("name", PRESETS)
@pytest.mark.parametrize("n", [2, 3, 5, 8])
def test_presets_are_strongly_connected_and_balanced(name: str, n: int) -> None:
    g = Graph(n, preset_edges(name, n), name)
    assert g.strongly_connected()
    assert g.balanced()
    assert g.laplacian().sum(axis=1) == pytest.approx([0.0] * n)


def test_ring_direction_and_in_neighbours() -> None:
    g = Graph(4, preset_edges("ring", 4))
    assert (0, 1) in g.edges  # 0 sends to 1
    assert g.in_neighbours[1] == (0,)
    assert g.in_neighbours[0] == (3,)
    rev = Graph(4, preset_edges("reverse_ring", 4))
    assert rev.in_neighbours[0] == (1,)


def test_not_strongly_connected_and_unbalanced() -> None:
    g = Graph(3, frozenset({(0, 1), (1, 2)}))  # a chain: nothing comes back to 0
    assert not g.strongly_connected()
    assert not g.balanced()
    star = Graph(3, frozenset({(0, 1), (1, 0), (0, 2), (2, 0), (1, 2)}))
    assert star.strongly_connected()
    assert not star.balanced()


def test_schedule_switches_at_given_times() -> None:
    s = parse_schedule([{"at": 0, "preset": "ring"}, {"at": 57, "preset": "reverse_ring"}], "topology", 5)
    assert s.graph_at(0.0).name == "ring"
    assert s.graph_at(56.99).name == "ring"
    assert s.graph_at(57.0).name == "reverse_ring"
    assert s.in_neighbours(100.0, 0) == (1,)
    assert [(a, b) for a, b, _ in s.intervals(130.0)] == [(0.0, 57.0), (57.0, 130.0)]


@pytest.mark.parametrize(("raw", "path", "fragment"), [
    ([{"at": 0, "edges": [[0, 7]]}], "topology[0].edges[0]", "robot 7 does not exist (robots.count is 5)"),
    ([{"at": 0, "edges": [[1, 1]]}], "topology[0].edges[0]", "self-loop"),
    ([{"at": 0, "preset": "star"}], "topology[0].preset", "one of ring"),
    ([{"at": 0, "preset": "ring", "edges": []}], "topology[0]", "exactly one"),
    ([{"at": 0, "proximity": {"range": -1}}], "topology[0].proximity.range", "> 0"),
    ([{"at": 0, "preset": "ring"}, {"at": 0, "preset": "ring"}], "topology[1].at", "increase"),
    ([{"at": 3, "preset": "ring"}], "topology[0].at", "start at 0"),
    ([{"at": 0, "preset": "ring", "when": 1}], "topology[0].when", "unknown field"),
])
def test_schedule_errors_name_the_field(raw: object, path: str, fragment: str) -> None:
    with pytest.raises(MissionError) as exc:
        parse_schedule(raw, "topology", 5)
    assert exc.value.path == path
    assert fragment in str(exc.value)
