"""``fleet sim``: the whole fleet in one process, lockstep and deterministic.

Every robot runs its program through :class:`runtime.host.RobotHost` on an
in-memory transport: at tick k all robots step (each seeing its in-neighbours'
tick k-1 messages), then all publish. Given a seed the run is bit-for-bit
repeatable. Writes the run directory of DESIGN.md section 7.
"""

from __future__ import annotations

import heapq
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from runtime import rundir
from runtime.app import App, MissionLike, TickOutput
from runtime.faults import merge_link_stats, network_summary
from runtime.host import RobotHost, needs_truth, resume_state
from runtime.merge import (
    EVENTS,
    EVENTS_TOPIC,
    LINK,
    TOPOLOGY,
    TOPOLOGY_TOPIC,
    down_record,
    link_topic,
    topology_message,
)
from runtime.progress import LazyProgress
from runtime.recorder import Recorder, RecordingError
from runtime.robotfaults import RobotFaults
from runtime.transport.memory import MemoryBus
from runtime.view import attach_scene, wall_pacer
from runtime.world import TruthBoard


@dataclass
class SimResult:
    run_dir: Path
    summary: dict[str, Any]
    wall_time: float


def incarnations(seed: int, n: int) -> list[int]:
    """Deterministic incarnation ids for a simulated fleet (processes draw theirs at random)."""
    rng = np.random.default_rng([seed, 424242])
    return [int(v) for v in rng.integers(1, 2**62, size=n)]


def sim_run_id(seed: int) -> int:
    """The run id of a simulated fleet, from its seed (a launcher draws one at random); results
    do not depend on it."""
    return int(np.random.default_rng([seed, 515151]).integers(1, 2**63))


def simulate(app: App, mission: MissionLike, run_dir: Path, *, progress: bool | None = None,
             summarize: bool = True, live: Any = None, pace: float = 0.0,
             view_options: dict[str, Any] | None = None) -> SimResult:
    """``live``: a :class:`runtime.view.LiveServer` to show the run on; ``pace``: mission seconds
    per wall second (0: as fast as it goes)."""
    t_wall = time.perf_counter()
    run_dir.mkdir(parents=True, exist_ok=True)
    rundir.write_mission(run_dir, mission.resolved())
    bus = MemoryBus()
    faults: RobotFaults = getattr(mission, "robot_faults", None) or RobotFaults()
    n = mission.n_robots
    incs = incarnations(mission.seed, n)
    run = sim_run_id(mission.seed)
    truth = TruthBoard(n, mission.payload_shape[-1]) if needs_truth(mission) else None
    hosts: list[RobotHost | None] = [RobotHost(mission, app.robot(mission, i), bus, incs[i], truth, run=run)
                                     for i in range(n)]
    if truth is not None:  # every pose is known before the first tick
        for h in hosts:
            assert h is not None
            h.share_truth(0.0)
    offsets = [faults.clock_offset(i) for i in range(n)]
    restarts = [0] * n
    last_record: list[dict[str, Any] | None] = [None] * n
    finished: list[RobotHost] = []
    T = mission.sample_time
    n_ticks = int(np.floor(mission.duration / T + 1e-9)) + 1
    tick_wall: list[float] = []
    channels = dict(app.channels(mission))
    channels.update({link_topic(i): LINK for i in range(n)})
    channels[EVENTS_TOPIC] = EVENTS
    channels[TOPOLOGY_TOPIC] = TOPOLOGY
    links_k: dict[int, list[dict[str, Any] | None]] = {}
    # Ticks are events in true mission time: robot i's tick k (its clock reads k T) happens at
    # k T - offset_i. Each robot publishes as soon as it has ticked; a receiver uses the newest
    # estimate not stamped after its own tick time, so with no offsets this is exactly the
    # synchronous scheme (every robot at tick k uses its neighbours' estimates for t_k).
    queue = [(-offsets[i], i, 0) for i in range(n)]
    heapq.heapify(queue)
    pending: dict[int, list[TickOutput | None]] = {}
    done: dict[int, int] = {}
    next_k = 0
    with Recorder(run_dir / "run.mcap", channels) as rec, \
            LazyProgress(mission.duration, f"sim {mission.name}", enabled=progress) as bar:
        attach_scene(app, mission, rec, channels, live=live, pace=wall_pacer(pace), **(view_options or {}))  # the scene in run.mcap
        rec.add_metadata("run", {"mode": "sim", "mission": mission.name, "fleet": mission.fleet,
                                 "seed": str(mission.seed)})
        for f in faults.faults:
            if f.kind == "clock_offset":
                rec.write(EVENTS_TOPIC, 0.0, {"t": 0.0, "kind": f.kind, "robot": f.robot, "detail": f.describe()})
        t0 = time.perf_counter()
        while queue:
            tau, i, k = heapq.heappop(queue)
            if k + 1 < n_ticks:
                heapq.heappush(queue, (tau + T, i, k + 1))
            t = k * T  # the robot's own clock
            outs = pending.setdefault(k, [None] * n)
            host = hosts[i]
            if faults.down(i, tau):
                if host is not None:  # killed now: the process is gone, the robot stays put
                    rec.write(EVENTS_TOPIC, t, {"t": t, "kind": "kill", "robot": i, "detail": f"robot {i} killed"})
                    finished.append(host)
                    host.close()
                    hosts[i] = None
            else:
                if host is None:  # restarted: a new process, a new incarnation, the plant where it was
                    restarts[i] += 1
                    last = last_record[i]
                    resume = resume_state(last, restarts[i]) if last is not None else None
                    host = hosts[i] = RobotHost(mission, app.robot(mission, i, resume=resume), bus,
                                                incarnations(mission.seed + 7 * restarts[i], n)[i], truth,
                                                run=run)
                    rec.write(EVENTS_TOPIC, t, {"t": t, "kind": "restart", "robot": i,
                                                "detail": f"robot {i} restarted (incarnation {host.incarnation:x})"})
                if faults.stalled(i, tau):
                    if not faults.stalled(i, tau - T):
                        rec.write(EVENTS_TOPIC, t, {"t": t, "kind": "stall", "robot": i, "detail": f"robot {i} stalled"})
                    out = host.hold(t)
                else:
                    out = host.step(t)
                    host.publish(t + T, out, sent=t)
                outs[i] = out
                last_record[i] = out.record
                link = host.link_record(t, 0.0)
                links_k.setdefault(k, [None] * n)[i] = link
                rec.write(link_topic(i), t, link)
            done[k] = done.get(k, 0) + 1
            while done.get(next_k) == n:  # every robot has been through tick next_k: observe it
                kk = next_k
                outs_k = pending.pop(kk)
                done.pop(kk)
                records = [o.record if o is not None else down_record(last_record[j]) for j, o in enumerate(outs_k)]
                messages = app.observe(mission, kk * T, records)
                for topic, msg in messages.items():
                    rec.write(topic, kk * T, msg)
                rec.write(TOPOLOGY_TOPIC, kk * T, topology_message(kk * T, links_k.pop(kk, [None] * n)))
                now = time.perf_counter()
                tick_wall.append(now - t0)
                t0 = now
                m = messages.get("/fleet/metrics", {})
                bar.update(kk * T, f"est {m.get('estimation_error', float('nan')):.3g} m" if m else "")
                next_k += 1
    live = [h for h in hosts if h is not None]
    for h in live:
        h.close()
    if rec.error is not None:  # the simulation ran to its end, its recording did not: no summary
        raise RecordingError(rec.path, rec.error, rec.dropped)
    wall = time.perf_counter() - t_wall
    summary: dict[str, Any] = {
        "mode": "sim",
        "mission": mission.name,
        "ticks": n_ticks,
        "wall_time_s": wall,
        "realtime_factor": mission.duration / wall if wall > 0 else None,
        "tick_wall_ms": {"mean": 1e3 * float(np.mean(tick_wall)), "max": 1e3 * float(np.max(tick_wall))},
        "robots": {str(h.robot_id): h.stats() for h in finished + live},
        "network": network_summary(merge_link_stats([h.stats().get("faults", {}) for h in finished + live]),
                                   getattr(mission, "network_faults", None), mission.duration),
    }
    if summarize:
        summary.update(app.summarize(mission, run_dir))
    rundir.write_json(run_dir / "summary.json", summary)
    return SimResult(run_dir, summary, wall)
