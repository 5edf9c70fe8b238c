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
