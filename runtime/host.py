"""Hosting one robot program on a transport: the part of a tick that is not the robot's.

Both hosts use :class:`RobotHost`: the lockstep simulator calls :meth:`step` for
every robot and then :meth:`publish` for every robot (so that at tick k every
robot sees its neighbours' tick k-1 messages), and the agent process calls them
back to back at each deadline.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from runtime import envelope
from runtime.app import MissionLike, RobotProgram, TickOutput
from runtime.faults import FaultyTransport, est_sender
from runtime.inbox import Inbox, max_age_ticks
from runtime.keys import est_key, truth_key
from runtime.transport.base import Subscription, Transport
from runtime.world import TruthBoard, decode_truth, encode_truth


def potential_in_neighbours(mission: MissionLike, robot: int) -> tuple[int, ...]:
    """Every robot that may send to ``robot`` at some time of the schedule (subscribe to these only)."""
    senders: set[int] = set()
    for g in mission.topology.graphs:
        if g.proximity is not None:
            return tuple(j for j in range(mission.n_robots) if j != robot)
        senders.update(g.in_neighbours[robot])
    return tuple(sorted(senders))


def resume_state(record: dict[str, Any], restart: int) -> dict[str, Any]:
    """What a restarted robot program resumes from: its body where its last record saw it."""
    return {"position": record["true_position"], "heading": record.get("heading"), "restart": restart}


def needs_truth(mission: MissionLike) -> bool:
    """Does the simulated physics need every robot's true pose (proximity links, laser)?"""
    return mission.topology.needs_positions() or bool(getattr(mission, "needs_truth", False))


@dataclass
class LinkUse:
    """What one tick used from one in-neighbour."""

    sender: int
    age: float


class RobotHost:
    def __init__(self, mission: MissionLike, program: RobotProgram, transport: Transport,
                 incarnation: int, truth: TruthBoard | None = None, key: bytes | None = None,
                 run: int = 0) -> None:
        self.mission = mission
        self.program = program
        self.robot_id = program.robot_id
        self.now = 0.0  # the robot's own mission time of the tick in progress
        faults = getattr(mission, "network_faults", None)
        if faults is not None and faults.enabled:
            # Faults act where a real network would: on each link into this robot, seeded per link.
            transport = FaultyTransport(transport, faults, receiver=program.robot_id, seed=mission.seed,
                                        clock=lambda: self.now, sender_of=est_sender(mission.fleet))
        self.transport = transport
        self.faulty = isinstance(transport, FaultyTransport)
        self.incarnation = incarnation
        self.key = est_key(mission.fleet, self.robot_id)
        self.fleet_key = key
        self.inbox = Inbox(mission.fleet, mission.n_robots, tuple(mission.payload_shape), key=key, run=run)
        self.run = run
        self._max_age = max_age_ticks(mission.max_age, mission.sample_time)
        self.subs: dict[int, Subscription] = {
            j: transport.subscribe(est_key(mission.fleet, j))
            for j in potential_in_neighbours(mission, self.robot_id)
        }
        # Ground truth of the other robots: shared in memory (sim), or over truth keys (run).
        self._truth_subs: dict[int, Subscription] = {}
        self.truth = truth
        if truth is None and needs_truth(mission):
            self.truth = TruthBoard(mission.n_robots, mission.payload_shape[-1])
            self._truth_subs = {j: transport.subscribe(truth_key(mission.fleet, j))
                                for j in range(mission.n_robots) if j != self.robot_id}
        attach = getattr(program, "attach_truth", None)
        if attach is not None and self.truth is not None:
            attach(self.truth)
        declare = getattr(transport, "declare", None)
        if declare is not None:
            declare(self.key)
            if self._truth_subs:
                declare(truth_key(mission.fleet, self.robot_id))
        self.seq = 0
        self.sent = 0
        self.last_ages: dict[int, float] = {}
        self._last_link_t: float | None = None
        self.safe_stop = False
        self.last_missing: list[int] = []

    def step(self, t: float) -> TickOutput:
        """Take in what arrived, pick the fresh in-neighbour estimates in force at t, tick."""
        self.now = t
        T = self.mission.sample_time
        k = round(t / T)  # the tick of t = k T
        for j, sub in self.subs.items():
            for payload in sub.drain():
                self.inbox.offer(payload, expected_src=j, now=k)
        self._take_truth()
        positions = self.truth.positions if self.truth is not None else None
        senders = self.mission.topology.in_neighbours(t, self.robot_id, positions)
        fresh = self.inbox.fresh(senders, k, self._max_age)
        self.last_ages = {j: (k - env.k) * T for j, env in fresh.items()}
        self.last_missing = [j for j in senders if j not in fresh]
        if fresh or self._last_link_t is None:
            self._last_link_t = t
        timeout = getattr(self.mission, "link_timeout", None)
        # Cut off from every in-neighbour for too long: stop the robot rather than drive on
        # stale estimates, until a fresh estimate arrives again.
        self.safe_stop = bool(timeout is not None and senders and t - self._last_link_t > timeout)
        faults = getattr(self.mission, "robot_faults", None)
        if hasattr(self.program, "actuators_enabled"):
            # A blocked robot: its process runs, its commands do not move it.
            blocked = faults is not None and faults.blocked(self.robot_id, t)
            self.program.actuators_enabled = not (blocked or self.safe_stop)
        if hasattr(self.program, "deviations"):
            # bias, slip, map_offset: the robot moves or measures itself otherwise than commanded.
            self.program.deviations = faults.deviations(self.robot_id, t) if faults is not None else ()
        out = self.program.tick(t, {j: env.data for j, env in fresh.items()})
        self.share_truth(t + self.mission.sample_time)
        return out

    def hold(self, t: float) -> TickOutput:
        """A stalled tick: nothing is read or sent; the robot keeps its last command for T."""
        self.now = t
        self._take_truth()
        positions = self.truth.positions if self.truth is not None else None
        self.last_ages = {}
        self.last_missing = list(self.mission.topology.in_neighbours(t, self.robot_id, positions))
        out = TickOutput(publish=None, record=self.program.hold(t, self.mission.sample_time))
        self.share_truth(t + self.mission.sample_time)
        return out

    def _take_truth(self) -> None:
        if not self._truth_subs or self.truth is None:
            return
        dims = self.mission.payload_shape[-1]
        for sub in self._truth_subs.values():
            for payload in sub.drain():
                got = decode_truth(payload, self.mission.fleet, self.mission.n_robots, dims)
                if got is not None:
                    self.truth.set(got[0], got[1], got[2], got[3])

    def share_truth(self, t: float) -> None:
        """After a tick: make the robot's true pose (now at t) known to the others' physics."""
        if self.truth is None:
            return
        get = getattr(self.program, "truth", None)
        if get is None:
            return
        pose = get()
        self.truth.set(self.robot_id, t, pose["position"], pose.get("heading"))
        if self._truth_subs:
            self.transport.publish(truth_key(self.mission.fleet, self.robot_id),
                                   encode_truth(self.mission.fleet, self.robot_id, t, pose["position"],
                                                pose.get("heading")))

    def bind_run(self, run: int) -> None:
        """Send and accept estimates of run ``run`` only (the agent learns it from the start)."""
        self.run = self.inbox.run = run

    def publish(self, t_payload: float, out: TickOutput, sent: float) -> None:
        """Send the tick's payload, stamped with the tick and mission time it refers to and the send time."""
        if out.publish is None:
            return
        self.seq += 1
        self.transport.publish(
            self.key,
            envelope.encode(self.mission.fleet, self.robot_id, self.incarnation, self.seq,
                            t_payload, out.publish, sent=sent, key=self.fleet_key,
                            tick=round(t_payload / self.mission.sample_time), run=self.run),
        )
        self.sent += 1

    def link_record(self, t: float, lateness: float) -> dict[str, Any]:
        """The host's view of this tick's links (channel ``/robot/<i>/link``); cumulative counters."""
        used = sorted(self.last_ages)
        return {
            "t": t, "lateness": lateness, "used": used, "ages": [self.last_ages[j] for j in used],
            "missing": list(self.last_missing),
            "safe_stop": self.safe_stop,
            "sent": self.sent, "received": self.inbox.received, "accepted": self.inbox.accepted,
            "rejected": dict(self.inbox.rejected),
            **({"faults": self.transport.link_stats()} if self.faulty else {}),
        }

    def stats(self) -> dict[str, object]:
        return {
            "sent": self.sent,
            "received": self.inbox.received,
            "accepted": self.inbox.accepted,
            "rejected": dict(self.inbox.rejected),
            "accepted_per_sender": {str(k): v for k, v in sorted(self.inbox.per_sender.items())},
            "expected_per_sender": {str(k): self.inbox.expected(k) for k in sorted(self.inbox.per_sender)},
            **({"faults": self.transport.link_stats()} if self.faulty else {}),
        }

    def close(self) -> None:
        for sub in [*self.subs.values(), *self._truth_subs.values()]:
            sub.close()
        self.program.close()
