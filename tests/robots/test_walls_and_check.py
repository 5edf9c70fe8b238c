"""Walls that hold in a mission (contacts in summary.json and the headline) and ``fleet check``:
feasibility warnings (bodies, arena, wheel speed) ranked before the paper's assumptions, the
conservative gain conditions as information, identical intervals of a cycle grouped."""

from __future__ import annotations

import copy
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from robots import checks
from robots.app import FormationApp
from robots.arenas import ARENAS
from robots.mission import parse
from robots.plants.unicycle import KheperaIII
from runtime.cli import main
from runtime.runs import load_run
from runtime.sim import simulate
from tests.conftest import CONFIGS

R = KheperaIII().body_radius
UNICYCLE_CONFIGS = sorted(CONFIGS.glob("*unicycle*.yaml"))


def unicycle_mission(duration: float | None = None, shift: float = 0.0, **changes) -> dict:
    raw = yaml.safe_load((CONFIGS / "experiment1_unicycle.yaml").read_text())
    for piece in raw["centroid"]["path"]:  # experiment 1's U: line, semicircle, line
        for key in ("from", "to", "center"):
            if key in piece:
                piece[key] = [piece[key][0] + shift, piece[key][1]]
    if duration is not None:
        raw["duration"] = duration
    raw.update(changes)
    return raw


def write(tmp_path: Path, raw: dict, name: str = "m.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(raw))
    return p


# ------------------------------------------------------------ contacts in a mission


def test_a_path_out_of_the_room_holds_the_bodies_at_the_wall_and_counts_the_contacts(tmp_path):
    # The issue's run: experiment 1's U path 3 m east, through the x = 4.2 wall.
    res = simulate(FormationApp(), parse(unicycle_mission(45.0, shift=3.0)), tmp_path / "run",
                   progress=False)
    run = load_run(res.run_dir)
    room = ARENAS["room1"]
    for i in range(5):
        st = run.channel(f"/robot/{i}/state")
        clear = room.clearance(st["true_position"])
        assert clear.min() >= R - 1e-9          # never beyond a wall, at any tick
    c = res.summary["contacts"]
    assert c["known"]
    assert c["events"] > 0
    assert c["wall_ticks"] > 0
    assert c["ticks"] == sum(r["ticks"] for r in c["per_robot"]) > 0
    # The counts are the records' own flags.
    flagged = sum(int(bool(run.channel(f"/robot/{i}/state")["plant.contact.wall"].sum())) for i in range(5))
    assert flagged == sum(1 for r in c["per_robot"] if r["wall_ticks"])
    line = [h for h in res.summary["headline"] if h.startswith("contacts:")]
    assert line == [f"contacts: {c['events']} (robots {c['robots']}; {c['wall_ticks']} robot-ticks held by "
                    f"walls or obstacles, {c['robot_ticks']} by another robot; first at {c['first_at']:g} s): "
                    "commands drove bodies into walls or robots"]


def test_a_mission_that_keeps_clear_reports_no_contact(tmp_path):
    res = simulate(FormationApp(), parse(unicycle_mission(15.0)), tmp_path / "run", progress=False)
    assert res.summary["contacts"]["events"] == 0
    assert res.summary["contacts"]["known"]
    assert "contacts: none (no body was held back by a wall, an obstacle or another robot)" \
        in res.summary["headline"]


def test_point_robots_have_no_contact_count(tmp_path):
    res = simulate(FormationApp(), parse(yaml.safe_load((CONFIGS / "quick.yaml").read_text())),
                   tmp_path / "run", progress=False)
    assert "contacts" not in res.summary
    assert not any(h.startswith("contacts") for h in res.summary["headline"])


# ----------------------------------------------------------------- fleet check


def feasibility(raw: dict) -> list[str]:
    return [w for w in checks.check(parse(copy.deepcopy(raw))).warnings if w.startswith("feasibility:")]


def test_check_warns_of_a_formation_tighter_than_bodies_and_avoidance(tmp_path, capsys):
    raw = unicycle_mission()
    raw["formation"][0]["shape"]["spacing"] = 0.15    # V arms: neighbours 0.15 m apart
    ws = feasibility(raw)
    assert len(ws) == 1
    assert re.search(r"formation\[0\] \(v, from 0 s\) puts robots \d and \d 0\.15 m apart", ws[0])
    assert "need 0.23 m" in ws[0]
    assert main(["check", "--strict", str(write(tmp_path, raw))]) == 1
    assert "warning: feasibility: formation[0]" in capsys.readouterr().out
    # Overlapping bodies are named as such; without avoidance only the bodies count.
    raw["formation"][0]["shape"]["spacing"] = 0.1
    assert "overlap" in feasibility(raw)[0]
    raw["formation"][0]["shape"]["spacing"] = 0.2
    assert feasibility(raw)                           # 0.2 < 0.13 + 0.10
    raw["plant"]["avoidance"] = False
    assert feasibility(raw) == []                     # 0.2 > 0.13: the bodies fit


def test_check_warns_of_a_path_that_leaves_the_arena():
    ws = feasibility(unicycle_mission(shift=3.0))
    assert len(ws) == 1
    assert ws[0].startswith("feasibility: the reference leaves arena room1: robots 0, 1, 2, 3, 4 ")
    assert "outside the walls or inside an obstacle" in ws[0]
    # Half a metre east is still inside (the room is 4.2 m wide, the U's east side at 3.3 m).
    assert feasibility(unicycle_mission(shift=0.5)) == []


def test_check_warns_when_the_reference_is_faster_than_the_wheels():
    raw = unicycle_mission()
    raw["centroid"]["speed"] = {"cruise": 0.4, "accel": 0.2}
    ws = feasibility(raw)
    assert any("the wheels allow 0.315 m/s" in w for w in ws)
    raw = yaml.safe_load((CONFIGS / "experiment1_unicycle_saturated.yaml").read_text())
    assert feasibility(raw) == []
    raw["control"]["max_speed"] = 0.5
    assert feasibility(raw) == ["feasibility: control.max_speed 0.5 m/s is above the wheels' 0.315 m/s: "
                                "the wheels, not the scaled law (eq. 46), bound the robots' speed"]


@pytest.mark.parametrize("config", UNICYCLE_CONFIGS, ids=lambda p: p.name)
def test_the_bundled_unicycle_missions_are_feasible(config):
    assert feasibility(yaml.safe_load(config.read_text())) == []


def cycling_mission() -> dict:
    """8 unicycles, a topology cycling every 20 s between a ring, the reverse ring and an
    unbalanced graph, a formation too tight and a path through the east wall."""
    raw = unicycle_mission(duration=160.0, shift=2.0)
    raw["robots"] = {"count": 8, "dims": 2, "initial": [[0.8 + 0.3 * (k % 4), 0.8 + 0.4 * (k // 4)]
                                                        for k in range(8)]}
    raw["formation"] = [{"at": 0, "shape": {"kind": "circle", "radius": 0.25}, "heading": "path"}]
    ring = [[k, (k + 1) % 8] for k in range(8)]
    raw["topology"] = {"cycle": [{"preset": "ring"}, {"preset": "reverse_ring"},
                                 {"edges": ring + [[0, 4]]}], "every": 20}
    return raw


def test_check_groups_identical_intervals_and_ranks_its_warnings(tmp_path, capsys):
    raw = cycling_mission()
    assert main(["check", str(write(tmp_path, raw))]) == 0
    out = capsys.readouterr().out.splitlines()
    # Eight intervals of three graphs: three lines, each listing its intervals.
    topo = [line for line in out if line.startswith("topology[")]
    assert [line.split(" s: ")[0] for line in topo] == [
        "topology[0, 3, 6] ring [0, 20), [60, 80), [120, 140)",
        "topology[1, 4, 7] reverse_ring [20, 40), [80, 100), [140, 160)",
        "topology[2, 5] [40, 60), [100, 120)",
    ]
    assert "centroid path: 4.999 m, the centroid arrives at t = 142.5 s (17.52 s before the mission ends)" in out
    warnings = [line.removeprefix("warning: ") for line in out if line.startswith("warning: ")]
    kinds = [w.split(":")[0] for w in warnings]
    # Feasibility first (bodies, arena), then the paper's assumptions; nothing else.
    assert kinds == ["feasibility"] * 2 + ["paper's assumptions"] * (len(kinds) - 2)
    assert "formation[0] (circle" in warnings[0]
    assert "leaves arena room1" in warnings[1]
    assert any("topology[2, 5] [40, 60), [100, 120) s is not balanced" in w for w in warnings[2:])
    # Identical intervals give one warning, not one per interval.
    assert sum("is not balanced" in w for w in warnings) == 1
    # The conservative condition is one line of information, after the rest, not a warning.
    info = [line for line in out if line.startswith("information: eq. 32")]
    assert len(info) == 1
    assert not any("eq. 32" in w or "conservative" in w for w in warnings)
    assert out.index(info[0]) < out.index("warning: " + warnings[0])


def test_strict_fails_on_warnings_not_on_information(tmp_path, capsys):
    # experiment 1's gains do not meet eq. 32 (information only): --strict passes.
    assert main(["check", "--strict", str(CONFIGS / "experiment1_unicycle.yaml")]) == 0
    out = capsys.readouterr().out
    assert "information: eq. 32" in out
    assert "warning:" not in out
    assert main(["check", "--strict", str(write(tmp_path, cycling_mission()))]) == 1


def test_a_mission_that_ends_before_the_centroid_arrives_says_so():
    lines = checks.check(parse(unicycle_mission(duration=60.0))).lines
    assert any(re.fullmatch(r"centroid path: 4\.999 m, the centroid arrives at t = 142\.5 s, after the mission "
                            r"ends \(60 s\): it covers [\d.]+ m of 4\.999 m", line) for line in lines)


def test_check_warns_of_a_blend_that_brings_robots_nearer_than_the_bodies_allow(tmp_path, capsys):
    # Experiment 2's line-to-circle blend: with robot k at corner k two robots cross (the
    # settled line and circle keep 0.4 m and 0.59 m); the shipped slots keep them apart.
    raw = yaml.safe_load((CONFIGS / "experiment2_unicycle.yaml").read_text())
    assert feasibility(raw) == []
    circle = raw["formation"][1]["shape"]
    del circle["slots"], circle["phase_deg"]
    ws = feasibility(raw)
    assert len(ws) == 1
    m = re.fullmatch(r"feasibility: formation\[1\] \(circle\) blends in from 90 s over 30 s and brings robots "
                     r"(\d) and (\d) (\S+) m apart, centre to centre, at (\S+) s \(the shapes blended keep 0.4 m\); "
                     r"the bodies \(0.13 m across\) overlap there; .*", ws[0])
    assert m, ws[0]
    i, j, d, t = int(m[1]), int(m[2]), float(m[3]), float(m[4])
    assert 90 < t < 120
    assert d < 2 * R
    # The reported approach is the blended reference's own, at the time given.
    mission = parse(copy.deepcopy(raw))
    p = mission.reference.formation.offsets_at(t)[0]
    assert float(np.hypot(*(p[i, :2] - p[j, :2]))) == pytest.approx(d, abs=1e-3)
    # Nearer than the avoidance distance but clear of the bodies: the avoidance is named.
    circle["phase_deg"] = 180
    ws = feasibility(raw)
    assert len(ws) == 1
    assert "plus the avoidance distance (0.1 m) need 0.23 m" in ws[0]
    raw["plant"]["avoidance"] = False
    assert feasibility(raw) == []                     # 0.147 m > 0.13 m: the bodies pass
    raw["plant"]["avoidance"] = True
    assert main(["check", "--strict", str(write(tmp_path, raw))]) == 1
    assert "warning: feasibility: formation[1] (circle) blends in" in capsys.readouterr().out


def test_check_names_a_robot_whose_only_in_neighbour_is_one_robot_or_one_host(tmp_path, capsys):
    raw = yaml.safe_load((CONFIGS / "experiment1.yaml").read_text())
    # A directed ring: every robot hears one robot. Without link_timeout: information.
    rep = checks.check(parse(copy.deepcopy(raw)))
    assert not any(w.startswith("resilience:") for w in rep.warnings)
    info = [line for line in rep.lines if "a single in-neighbour" in line]
    assert len(info) == 2  # the ring and the reverse ring
    assert info[0].startswith("information: topology[0] [0, 57) s: every robot hears a single in-neighbour "
                              "(4->0, 0->1, 1->2, 2->3, 3->4)")
    assert "(1->0, 2->1, 3->2, 4->3, 0->4)" in info[1]
    # With link_timeout the robot stops when it is lost: a warning, and --strict fails.
    raw["network"] = {"link_timeout": 2}
    ws = [w for w in checks.check(parse(copy.deepcopy(raw))).warnings if w.startswith("resilience:")]
    assert len(ws) == 2
    assert "with network.link_timeout 2 s it then safe-stops" in ws[0]
    assert main(["check", "--strict", str(write(tmp_path, raw))]) == 1
    assert "warning: resilience: topology[0] [0, 57) s: every robot hears" in capsys.readouterr().out
    # Only robot 4 hears one robot (3); every other robot hears two.
    edges = [[j, i] for i in range(4) for j in range(5) if j != i and (i - j) % 5 in (1, 2)] + [[3, 4]]
    raw["topology"] = [{"at": 0, "edges": edges}]
    m = parse(copy.deepcopy(raw))
    (w,) = checks.single_in_neighbours(m)
    assert w.startswith("topology[0] [0, 170) s: robot 4 hears a single in-neighbour (3->4):")
    # Two in-neighbours per robot: nothing by robot; by host, robot 4's two (2, 3) on host b.
    edges[-1:] = [[2, 4], [3, 4]]
    raw["topology"] = [{"at": 0, "edges": edges}]
    m = parse(copy.deepcopy(raw))
    assert checks.single_in_neighbours(m) == []
    hosts = {0: "a", 1: "c", 2: "b", 3: "b", 4: "c"}
    (w,) = checks.single_in_neighbours(m, hosts)
    assert w.startswith("topology[0] [0, 170) s: host b runs every in-neighbour of robot 4 (on other hosts)")
    # In-neighbours on the robot's own host go down with it: not named.
    assert not any("robot 4 " in w for w in checks.single_in_neighbours(m, {**hosts, 4: "b"}))
    raw["topology"] = [{"at": 0, "preset": "complete"}]
    assert checks.single_in_neighbours(parse(copy.deepcopy(raw)), hosts) == []
