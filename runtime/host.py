"""Hosting one robot program on a transport and a clock: the part of a tick that is not the robot's.

``RobotHost(mission, program, transport, ...)`` and its loop :meth:`RobotHost.loop` on a
:class:`runtime.clock.Clock` are the one robot loop of both hosts: ``fleet sim`` runs every
robot's loop on one :class:`runtime.clock.SteppedClock` and one in-memory bus, a ``fleet
run`` agent runs its robot's loop on a :class:`runtime.clock.WallClock` and Zenoh. Each tick
the host takes in what arrived, picks the fresh in-neighbour payloads in force, hands them
to the program (:class:`runtime.app.TickInput`) and publishes what it returns.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

from runtime import envelope
from runtime.app import (
    SEES_OTHERS,
    TRUTH,
    HasTruth,
    MissionLike,
    RobotProgram,
    SeesOthers,
    TickInput,
    TickOutput,
)
from runtime.clock import Clock
from runtime.faults import FaultyTransport, est_sender
from runtime.inbox import Inbox, max_age_ticks
from runtime.keys import est_key, truth_key
from runtime.transport.base import PubSub, Subscription
from runtime.world import TruthBoard, decode_truth, encode_truth


def potential_in_neighbours(mission: MissionLike, robot: int) -> tuple[int, ...]:
    """Every robot that may send to ``robot`` at some time of the schedule (subscribe to these only)."""
    senders: set[int] = set()
    for g in mission.run_spec().topology.graphs:
        if g.proximity is not None:
            return tuple(j for j in range(mission.n_robots) if j != robot)
        senders.update(g.in_neighbours[robot])
    return tuple(sorted(senders))


def needs_truth(mission: MissionLike) -> bool:
    """Does the simulated physics need every robot's true pose (proximity links, laser)?"""
    return mission.run_spec().shares_truth


@dataclass(slots=True)
class TickEvent:
    """One tick the loop went through, handed to its host's ``on_tick``."""

    k: int
    t: float
    """The robot's mission time of tick k [s]."""
    lateness: float
    """How late the tick woke [s]; NaN for a tick that passed while the loop overslept."""
    out: TickOutput
    held: bool
    """No decision was made: the process was stalled (or overslept); the last command was held."""
    work_s: float = 0.0
    """Wall time the step and publish took [s]."""


def tick_record(k: int, t: float, lateness: float, host: RobotHost, out: TickOutput) -> dict[str, Any]:
    """One tick as a robot process records it (``/agent/tick``), and as both hosts tally it for
    summary.json: the program's record plus the host's view of the links."""
    return {
        "k": k, **host.link_record(t, lateness),
        "accepted_per_sender": {str(j): c for j, c in sorted(host.inbox.per_sender.items())},
        "expected_per_sender": {str(j): host.inbox.expected(j) for j in sorted(host.inbox.per_sender)},
        "record": out.record,
    }


class RobotHost:
    def __init__(self, mission: MissionLike, program: RobotProgram, transport: PubSub,
                 incarnation: int, truth: TruthBoard | None = None, key: bytes | None = None,
                 run: int = 0) -> None:
        self.mission = mission
        self.spec = spec = mission.run_spec()
        self.T = spec.timing.sample_time
        self.program = program
        self.robot_id = program.robot_id
        self.now = 0.0  # the robot's own mission time of the tick in progress
        faults = spec.network_faults
        if faults.enabled:
            # Faults act where a real network would: on each link into this robot, seeded per link.
            transport = FaultyTransport(transport, faults, receiver=program.robot_id, seed=mission.seed,
                                        clock=lambda: self.now, sender_of=est_sender(mission.fleet))
        self.transport: PubSub = transport
        self.faulty = isinstance(transport, FaultyTransport)
        self.incarnation = incarnation
        self.key = est_key(mission.fleet, self.robot_id)
        self.fleet_key = key
        self.inbox = Inbox(mission.fleet, mission.n_robots, tuple(mission.payload_shape), key=key, run=run)
        self.run = run
        self._max_age = max_age_ticks(spec.links.max_age, self.T)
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
        self._shares_pose = TRUTH in program.capabilities
        if SEES_OTHERS in program.capabilities and self.truth is not None:
            cast(SeesOthers, program).attach_truth(self.truth)
        transport.declare(self.key)
        if self._truth_subs:
            transport.declare(truth_key(mission.fleet, self.robot_id))
        self.seq = 0
        self.sent = 0
        self.missed = 0  # ticks passed while the loop overslept (held, not stepped)
        self.last_ages: dict[int, float] = {}
        self._last_link_t: float | None = None
        self.safe_stop = False
        self.last_missing: list[int] = []

    async def loop(self, clock: Clock, *, anchor: float, period: float, first: int, end: int,
                  on_tick: Callable[[TickEvent], None], stalled: Callable[[float], bool] | None = None,
                  should_stop: Callable[[], bool] | None = None) -> int:
        """Tick k = ``first`` .. ``end`` - 1, tick k due at clock time ``anchor + k * period``.

        Each tick: wait for its deadline; if the loop woke more than a period late (the process
        was stopped or starved), the ticks due meanwhile are held (:meth:`hold`: no decision, no
        message, the last command kept); if ``stalled(deadline)`` (a simulated stall) the tick is
        held; else the host steps the program and publishes. ``on_tick`` gets every tick gone
        through, in order. ``should_stop()`` is asked before each wait. Returns the next tick.
        """
        T = self.T
        k = first
        while k < end and not (should_stop is not None and should_stop()):
            deadline = anchor + k * period
            await clock.sleep_until(deadline)
            late = clock.now() - deadline
            if late > period:
                # Overslept (stalled or overloaded): the ticks that were due meanwhile made no
                # decision and sent nothing, while the robot kept executing its last command.
                skipped = min(int(late // period), end - k)
                for j in range(k, k + skipped):
                    on_tick(TickEvent(j, j * T, math.nan, self.hold(j * T), held=True))
                self.missed += skipped
                k += skipped
                if k >= end:
                    break
                late -= skipped * period
            t = k * T
            if stalled is not None and stalled(deadline):
                on_tick(TickEvent(k, t, late, self.hold(t), held=True))
            else:
                w0 = time.perf_counter()
                out = self.step(t)
                self.publish(t + T, out, sent=t)
                on_tick(TickEvent(k, t, late, out, held=False, work_s=time.perf_counter() - w0))
            k += 1
        return k

    def step(self, t: float) -> TickOutput:
        """Take in what arrived, pick the fresh in-neighbour estimates in force at t, tick."""
        self.now = t
        T, spec, inbox = self.T, self.spec, self.inbox
        k = spec.timing.tick_of(t)  # the tick of t = k T
        offer = inbox.offer
        for j, sub in self.subs.items():
            for payload in sub.drain():
                offer(payload, expected_src=j, now=k)
        if self._truth_subs:
            self._take_truth()
        positions = self.truth.positions if self.truth is not None else None
        senders = spec.topology.in_neighbours(t, self.robot_id, positions)
        fresh = inbox.fresh(senders, k, self._max_age)
        self.last_ages = {j: (k - env.k) * T for j, env in fresh.items()}
        self.last_missing = [j for j in senders if j not in fresh]
        if fresh or self._last_link_t is None:
            self._last_link_t = t
        timeout = spec.links.link_timeout
        # Cut off from every in-neighbour for too long: stop the robot rather than drive on
        # stale estimates, until a fresh estimate arrives again.
        self.safe_stop = bool(timeout is not None and senders and t - self._last_link_t > timeout)
        # A blocked robot: its process runs, its commands do not move it.
        rf = spec.robot_faults
        blocked = rf.blocked(self.robot_id, t) if rf.faults else False
        out = self.program.tick(TickInput(t, {j: env.data for j, env in fresh.items()},
                                          actuators_enabled=not (blocked or self.safe_stop),
                                          # bias, slip, map_offset: the robot moves or measures itself otherwise
                                          deviations=rf.deviations(self.robot_id, t) if rf.faults else ()))
        self.share_truth(t + T)
        return out

    def hold(self, t: float) -> TickOutput:
        """A stalled tick: nothing is read or sent; the robot keeps its last command for T."""
        self.now = t
        self._take_truth()
        positions = self.truth.positions if self.truth is not None else None
        self.last_ages = {}
        self.last_missing = list(self.spec.topology.in_neighbours(t, self.robot_id, positions))
        out = TickOutput(publish=None, record=self.program.hold(t, self.T))
        self.share_truth(t + self.T)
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
        if self.truth is None or not self._shares_pose:
            return
        pose = cast(HasTruth, self.program).truth()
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
                            tick=self.spec.timing.tick_of(t_payload), run=self.run),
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
            **self._fault_stats(),
        }

    def link_stats(self) -> dict[str, dict[str, Any]]:
        """The fault injector's counters per incoming link ({} when the transport injects none)."""
        t = self.transport
        return t.link_stats() if isinstance(t, FaultyTransport) else {}

    def _fault_stats(self) -> dict[str, Any]:
        """``{"faults": per-link counters}`` when the transport injects faults, else nothing."""
        return {"faults": self.link_stats()} if self.faulty else {}

    def stats(self) -> dict[str, object]:
        return {
            "sent": self.sent,
            "received": self.inbox.received,
            "accepted": self.inbox.accepted,
            "rejected": dict(self.inbox.rejected),
            "accepted_per_sender": {str(k): v for k, v in sorted(self.inbox.per_sender.items())},
            "expected_per_sender": {str(k): self.inbox.expected(k) for k in sorted(self.inbox.per_sender)},
            **self._fault_stats(),
        }

    def close(self) -> None:
        for sub in [*self.subs.values(), *self._truth_subs.values()]:
            sub.close()
        self.program.close()
