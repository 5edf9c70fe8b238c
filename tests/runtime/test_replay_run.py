"""A listener records the signed start and stop of one `fleet run` and replays them into the
next run of the same fleet with the same key: the later run is not stopped early, no robot
starts from the old start, and the replays are counted as `replay`.

Real processes on loopback: one Zenoh router of the test (multicast scouting off) serves
both runs (`fleet run --router`), so the recorder is subscribed before the first run starts.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from runtime import keys, zenohcfg
from tests.conftest import CONFIGS
from tests.runtime.fleetproc import fleet_process, injecting, wait_until

pytestmark = pytest.mark.processes

FLEET = "replayrun"


def test_a_recorded_start_and_stop_replayed_into_a_later_run_change_nothing(tmp_path: Path) -> None:
    from runtime.transport.zenoh import Hub, ZenohTransport

    raw = yaml.safe_load((CONFIGS / "quick.yaml").read_text())
    raw.update({"name": FLEET, "fleet": FLEET, "duration": 9.0})
    mission = tmp_path / "m.yaml"
    mission.write_text(yaml.safe_dump(raw))
    n_ticks = 31
    key_file = tmp_path / "fleet.key"
    key_file.write_bytes(b"one key for both runs of this fleet")
    port = zenohcfg.free_udp_port()
    with Hub([f"udp/127.0.0.1:{port}"]) as hub:
        hub.wait_ready()
        tap = ZenohTransport(hub.session, own_session=False, depth=64)
        try:
            starts, stops = tap.subscribe(keys.ctl_key(FLEET, "start")), tap.subscribe(keys.ctl_key(FLEET, "stop"))
            recorded: dict[str, list[bytes]] = {"start": [], "stop": []}

            def record() -> bool:
                recorded["start"] += starts.drain()
                recorded["stop"] += stops.drain()
                return bool(recorded["stop"])

            args = ["run", str(mission), "--speed", "10", "--no-progress", "--router", hub.endpoint,
                    "--fleet-key-file", str(key_file)]
            with fleet_process([*args, "--out", str(tmp_path / "run1")]) as p:
                assert p.wait(timeout=120) == 0, "".join(p.err)
            wait_until(record, 10, "the first run's stop message")
            assert recorded["start"]
            old_start, old_stop = recorded["start"][0], recorded["stop"][-1]

            def replay(_k: int) -> None:
                hub.session.put(keys.ctl_key(FLEET, "start"), old_start)
                hub.session.put(keys.ctl_key(FLEET, "stop"), old_stop)

            out = tmp_path / "run2"
            with injecting(replay, period=0.02) as rounds, fleet_process([*args, "--out", str(out)]) as p:
                assert p.wait(timeout=120) == 0, "".join(p.err)
            assert rounds["rounds"] > 20
        finally:
            tap.close()
    summary = json.loads((out / "summary.json").read_text())
    robots = summary["robots"]
    assert {i: r["ticks"] for i, r in robots.items()} == {str(i): n_ticks for i in range(4)}  # nobody stopped early
    assert all(set(r["rejected"]) == {"replay"} for r in robots.values()), robots
    assert all(r["rejected"]["replay"] >= 10 for r in robots.values()), robots
    logs = []
    for i in range(4):
        stats = json.loads((out / "robots" / f"robot-{i}.json").read_text())
        first = json.loads((tmp_path / "run1" / "robots" / f"robot-{i}.json").read_text())
        assert stats["run"] != first["run"]
        logs.append((out / "logs" / f"robot-{i}.log").read_text())
        assert "stop message rejected (replay" in logs[-1]  # replayed all along its ticks
        assert "stop requested by the launcher" not in logs[-1].split("done after")[0]
    # The old start is replayed every 20 ms while the robots start up, so some robot drained one
    # before the genuine start (a robot alive last may see the genuine one first).
    assert any("start message rejected (replay" in log for log in logs)
