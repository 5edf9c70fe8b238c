"""The run spec (runtime/runspec.py): one tick count and one set of defaults for every host."""

from __future__ import annotations

from pathlib import Path

import pytest

from runtime import missionfile, rundir
from runtime.fields import parse_network_faults, parse_schedule
from runtime.runspec import Links, RunSpec, Timing, tick_count

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@pytest.mark.parametrize(("duration", "T", "ticks"), [(1.0, 0.3, 4), (0.9, 0.3, 4), (0.3, 0.3, 2),
                                                      (60.0, 0.3, 201), (0.7, 0.1, 8), (1e-3, 1e-3, 2)])
def test_tick_count_covers_the_duration_including_a_whole_last_sample(duration, T, ticks):
    assert tick_count(duration, T) == ticks
    assert Timing(T, duration).n_ticks == ticks
    assert (ticks - 1) * T <= duration + 1e-9 < ticks * T


def test_timing_refuses_what_has_no_tick():
    with pytest.raises(ValueError, match="sample_time"):
        Timing(0.0, 1.0)
    with pytest.raises(ValueError, match="duration"):
        Timing(0.3, 0.2)


def test_the_usable_threshold_default_is_written_once():
    topo = parse_schedule(None, "topology", 3, 10.0)
    plain = RunSpec(Timing(0.1, 10.0), topo, Links(max_age=0.3))
    faulty = RunSpec(Timing(0.1, 10.0), topo, Links(max_age=0.3),
                     network_faults=parse_network_faults({"loss": 0.1}, "network", 3))
    assert plain.usable_threshold() == 0.5
    assert faulty.usable_threshold() is None  # judge injected faults only against a threshold one sets
    assert RunSpec(Timing(0.1, 10.0), topo, Links(0.3, min_usable_ratio=0.8),
                   network_faults=faulty.network_faults).usable_threshold() == 0.8


def test_a_mission_hands_over_one_run_spec_with_its_settings():
    _app, m = missionfile.load(CONFIGS / "quick.yaml")
    spec = m.run_spec()
    assert spec is m.run_spec()
    assert spec.timing.n_ticks == m.n_ticks == rundir.mission_ticks(m)
    assert spec.links.max_age == pytest.approx(3 * spec.timing.sample_time)  # the documented default
    assert spec.topology is m.topology
    assert spec.robot_faults is m.robot_faults


def test_the_runtime_reads_its_sections_without_the_app():
    """runtime.runspec.from_sections turns the raw topology, network and faults into the RunSpec."""
    from runtime.runspec import from_sections

    base = dict(n_robots=4, dims=2, sample_time=0.2, duration=10.0)
    spec = from_sections(topology=None, network=None, faults=None, **base)
    assert [g.name for g in spec.topology.graphs] == ["ring"]
    assert spec.links == Links(max_age=pytest.approx(0.6))  # 3 sample times
    assert not spec.network_faults.enabled
    assert not spec.robot_faults.enabled
    spec = from_sections(topology=[{"preset": "complete"}, {"at": 5, "edges": [[0, 1], [1, 0]]}],
                         network={"max_age": 1.0, "link_timeout": 2, "loss": 0.2,
                                  "links": [{"edges": [[1, 0]], "burst": {"p_gb": 0.1, "p_bg": 0.5}}]},
                         faults=[{"kind": "bias", "robot": 3, "at": 1, "duration": 2, "velocity": [0.1, 0]}],
                         **base)
    assert spec.topology.times == (0.0, 5.0)
    assert spec.topology.graph_at(6).edges == {(0, 1), (1, 0)}
    assert (spec.links.max_age, spec.links.link_timeout) == (1.0, 2.0)
    assert spec.network_faults.model_at(1, 0, 0.0).burst.p_bg == 0.5
    assert spec.network_faults.model_at(1, 0, 0.0).loss == 0.2  # inherited from the fleet-wide default
    assert spec.network_faults.model_at(0, 1, 0.0).burst is None
    assert spec.robot_faults.deviations(3, 2.0)[0].velocity == (0.1, 0.0)


@pytest.mark.parametrize(("sections", "message"), [
    ({"network": {"links": None}}, "network.links: expected a list, got None"),
    ({"network": {"loss": 1.5}}, "network.loss: expected a number <= 1, got 1.5"),
    ({"network": {"burst": {"p_gb": 0.1}}}, "network.burst.p_bg: required field is missing"),
    ({"faults": [{"kind": "kill", "robot": 4, "at": 1}]}, "faults[0].robot: robot 4 does not exist"),
    ({"faults": [{"kind": "kill", "robot": 0, "at": 11}]}, "faults[0].at: expected a number <= 10, got 11.0"),
    ({"faults": [{"kind": "clock_offset", "robot": 0, "offset": 1, "at": 0}]}, "faults[0].at: unknown field"),
    ({"topology": [{"preset": "ring"}, {"preset": "complete"}]}, "topology[1].at: required field is missing"),
    ({"topology": {"cycle": [{"preset": "ring"}], "every": 1e-4}}, "topology.every: a cycle switching every"),
    ({"network": {"links": [{"edges": [[0, 2]], "loss": 1}]}}, "network.links[0].edges[0]: link 0 -> 2 is in no"),
])
def test_a_wrong_runtime_section_is_refused_naming_its_field(sections, message):
    from runtime.errors import MissionError
    from runtime.runspec import from_sections

    raw = {"topology": None, "network": None, "faults": None, **sections}
    with pytest.raises(MissionError) as exc:
        from_sections(**raw, n_robots=4, dims=2, sample_time=0.2, duration=10.0)
    assert str(exc.value).startswith(message)
