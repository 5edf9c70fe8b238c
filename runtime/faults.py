"""Network faults injected on each directed link j->i (DESIGN.md section 6).

A real network loses, delays, duplicates and reorders messages on the way from
sender j to receiver i, and a partition cuts whole groups of robots apart. This
module does the same on the receiving side: :class:`FaultyTransport` wraps any
transport, and every subscription it hands out for robot j's key is the link
j->i, with its own random stream seeded from the mission seed and the link.
Given the seed and the order in which messages arrive on a link (deterministic
in the lockstep simulator), the fault pattern is the same bit for bit.

Fault models, evaluated at the mission time ``sent`` the message was published:

* Bernoulli loss with probability ``loss``;
* Gilbert-Elliott burst loss: a two-state (good/bad) Markov chain per link that
  steps once per message, with a loss probability per state;
* delay: the message is held until the receiver's mission clock reaches
  ``sent + delay``; a delay spread wider than the sample time reorders messages;
* duplication: a second copy with its own delay;
* partitions: in a time window, links between different groups are cut.

Time windows ``(t0, t1)`` are half-open, ``t0 <= t < t1``, like the topology
schedule. The formation math never sees any of this; it only sees fewer, older
or reordered estimates, which the inbox's staleness rule (``max_age``) handles.
"""

from __future__ import annotations

import heapq
import math
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from statistics import NormalDist
from typing import Any

import numpy as np

from runtime import schema
from runtime.envelope import open_payload
from runtime.errors import MissionError
from runtime.keys import est_key
from runtime.topology import Edge, Schedule
from runtime.transport.base import PubSub, Subscription

DROP_REASONS = ("partition", "loss", "burst")

DELAY_DISTS = ("uniform", "normal", "exponential")

DRAWS_PER_MESSAGE = 6
"""Uniform doubles consumed per offered message, whatever the model in force (see FaultySubscription)."""

_BLOCK = 64  # messages' worth of draws fetched from the generator at a time

_SLACK = 1e-9  # [s] a delay of exactly k sample times must not slip a tick on rounding

_STD_NORMAL = NormalDist()

Window = tuple[float, float]


def _in_window(window: Window | None, t: float) -> bool:
    return window is None or window[0] <= t < window[1]


def _check_probability(name: str, p: float) -> None:
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"{name} must be a probability in [0, 1], got {p!r}")


def _check_window(window: Window | None) -> None:
    if window is not None and not (math.isfinite(window[0]) and window[0] < window[1]):
        raise ValueError(f"window must be (t0, t1) with t0 < t1, got {window!r}")


@dataclass(frozen=True)
class GilbertElliott:
    """Two-state burst loss on one link.

    Parameters
    ----------
    p_gb, p_bg : float
        Per-message transition probabilities good->bad and bad->good.
    loss_good, loss_bad : float
        Loss probability of a message sent while the link is in that state.

    Each link starts in the good state. With ``loss_good = 0`` and ``loss_bad = 1``
    a burst of losses lasts 1/p_bg messages on average (geometric).
    """

    p_gb: float
    p_bg: float
    loss_good: float = 0.0
    loss_bad: float = 1.0

    def __post_init__(self) -> None:
        for name in ("p_gb", "p_bg", "loss_good", "loss_bad"):
            _check_probability(name, getattr(self, name))

    @property
    def stationary_loss(self) -> float:
        """Long-run loss fraction (p_bg*loss_good + p_gb*loss_bad)/(p_gb + p_bg).

        A chain that never moves (p_gb = p_bg = 0) stays in its initial good state.
        """
        total = self.p_gb + self.p_bg
        if total == 0.0:
            return self.loss_good
        # As a convex combination, so it stays within [loss_good, loss_bad] even for tiny p's.
        w = self.p_gb / total
        return self.loss_good + (self.loss_bad - self.loss_good) * w


@dataclass(frozen=True)
class Delay:
    """Transport delay of one message [s]; never negative.

    ``dist`` says how ``mean`` and ``jitter`` [s] are used:

    * ``"uniform"``: uniform on [max(0, mean - jitter), mean + jitter];
    * ``"normal"``: N(mean, jitter^2) conditioned on being >= 0 (a truncated
      normal, drawn exactly by inverse CDF, not clipped);
    * ``"exponential"``: mean + Exp(jitter), i.e. a fixed ``mean`` plus an
      exponential tail whose own mean is ``jitter`` (so the average delay is
      mean + jitter).

    With ``jitter = 0`` every message is delayed by exactly ``mean``.
    """

    mean: float
    jitter: float = 0.0
    dist: str = "uniform"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mean) and self.mean >= 0.0):
            raise ValueError(f"delay mean must be a finite number >= 0, got {self.mean!r}")
        if not (math.isfinite(self.jitter) and self.jitter >= 0.0):
            raise ValueError(f"delay jitter must be a finite number >= 0, got {self.jitter!r}")
        if self.dist not in DELAY_DISTS:
            raise ValueError(f"delay dist must be one of {', '.join(DELAY_DISTS)}, got {self.dist!r}")

    @property
    def active(self) -> bool:
        return self.mean > 0.0 or self.jitter > 0.0

    def sample(self, u: float) -> float:
        """The delay [s] for one uniform draw ``u`` in [0, 1) (inverse-CDF form: monotone in u)."""
        m, s = self.mean, self.jitter
        if s == 0.0:
            return m
        if self.dist == "uniform":
            lo = max(0.0, m - s)
            return lo + (m + s - lo) * u
        if self.dist == "exponential":
            return m - s * math.log1p(-u)
        a = _STD_NORMAL.cdf(-m / s)  # mass below 0, cut away
        p = min(max(a + (1.0 - a) * u, 2.0**-53), 1.0 - 2.0**-53)
        return max(0.0, m + s * _STD_NORMAL.inv_cdf(p))


@dataclass(frozen=True)
class LinkModel:
    """What a link does to each message: loss, burst loss, delay, duplication.

    Parameters
    ----------
    loss : float
        Bernoulli loss probability per message.
    burst : GilbertElliott or None
        Burst loss, independent of (and in addition to) ``loss``.
    delay : Delay or None
        None: a message is due at its send time.
    duplicate : float
        Probability that a delivered message arrives a second time.
    """

    loss: float = 0.0
    burst: GilbertElliott | None = None
    delay: Delay | None = None
    duplicate: float = 0.0

    def __post_init__(self) -> None:
        _check_probability("loss", self.loss)
        _check_probability("duplicate", self.duplicate)

    @property
    def expected_loss(self) -> float:
        """Long-run loss fraction 1 - (1 - loss)(1 - burst.stationary_loss)."""
        q = self.burst.stationary_loss if self.burst is not None else 0.0
        return 1.0 - (1.0 - self.loss) * (1.0 - q)

    @property
    def active(self) -> bool:
        """False when the model passes every message through unchanged."""
        burst = self.burst is not None and (self.burst.loss_good > 0.0 or self.burst.loss_bad > 0.0)
        delay = self.delay is not None and self.delay.active
        return self.loss > 0.0 or self.duplicate > 0.0 or burst or delay


@dataclass(frozen=True)
class LinkRule:
    """A link model in force on some links (None: every link) during a window (None: always)."""

    model: LinkModel
    links: frozenset[Edge] | None = None
    window: Window | None = None

    def __post_init__(self) -> None:
        _check_window(self.window)

    def applies(self, j: int, i: int, t: float) -> bool:
        return (self.links is None or (j, i) in self.links) and _in_window(self.window, t)


@dataclass(frozen=True)
class Partition:
    """During ``window``, every link between two different groups is cut.

    Robots listed in no group form one extra group together (they still talk to
    each other), so ``groups=({0, 1},)`` splits {0, 1} from everyone else.
    """

    window: Window
    groups: tuple[frozenset[int], ...]
    _group_of: dict[int, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_window(self.window)
        group_of: dict[int, int] = {}
        for g, members in enumerate(self.groups):
            for r in members:
                if r in group_of:
                    raise ValueError(f"robot {r} is in two partition groups")
                group_of[r] = g
        object.__setattr__(self, "_group_of", group_of)

    def separates(self, j: int, i: int) -> bool:
        """True when j and i are in different groups (whatever the time)."""
        return self._group_of.get(j, -1) != self._group_of.get(i, -1)

    def cuts(self, j: int, i: int, t: float) -> bool:
        return _in_window(self.window, t) and self.separates(j, i)


_NO_FAULT = LinkModel()


@dataclass(frozen=True)
class NetworkFaults:
    """All network faults of a mission.

    ``rules[0]`` is the fleet-wide default (every link, always); later rules
    override it on their links and windows, and the last matching rule wins.
    """

    rules: tuple[LinkRule, ...] = (LinkRule(_NO_FAULT),)
    partitions: tuple[Partition, ...] = ()

    def model_at(self, j: int, i: int, t: float) -> LinkModel:
        """The link model of j->i for a message sent at mission time ``t`` [s]."""
        for rule in reversed(self.rules):
            if rule.applies(j, i, t):
                return rule.model
        return _NO_FAULT

    def cut(self, j: int, i: int, t: float) -> bool:
        """True when a partition cuts j->i at mission time ``t`` [s]."""
        return any(p.cuts(j, i, t) for p in self.partitions)

    @property
    def enabled(self) -> bool:
        """False when there is nothing to inject (the wrapper is then the identity)."""
        return bool(self.partitions) or any(r.model.active for r in self.rules)

    def windows(self, j: int, i: int) -> list[Window]:
        """Every window that can change what link j->i does."""
        out = [r.window for r in self.rules if r.window is not None and (r.links is None or (j, i) in r.links)]
        return out + [p.window for p in self.partitions if p.separates(j, i)]


# ----------------------------------------------------------------------------- checks


def check_override_edges(raw_links: object, path: str, schedule: Schedule) -> None:
    """Refuse a ``network.links`` override on a link no graph of the schedule has.

    Such a link never carries a message, so the override would change nothing: it is a
    mistake (a reversed ``[i, j]``, a robot id off by one). ``raw_links`` is the parsed
    list (already validated); a proximity graph may have any link, so nothing is refused.
    """
    if not isinstance(raw_links, list) or any(g.proximity is not None for g in schedule.graphs):
        return
    graphs = {id(g): g for g in schedule.graphs}.values()
    for k, item in enumerate(raw_links):
        edges = item.get("edges") if isinstance(item, Mapping) else None
        for m, (j, i) in enumerate(edges or ()):
            if not any((j, i) in g.edges for g in graphs):
                raise MissionError(schema.join(schema.join(schema.join(path, k), "edges"), m),
                                   f"link {j} -> {i} is in no topology graph of the mission (robot {j} never "
                                   f"sends to {i}), so this override would change nothing")


# ----------------------------------------------------------------------------- the wrapper


def link_rng(seed: int, j: int, i: int) -> np.random.Generator:
    """The random stream of link j->i for mission seed ``seed``."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, 0xFA17, j, i])))


class FaultySubscription:
    """The link j->i: the inner subscription's payloads, faulted.

    Each payload is opened once (:func:`runtime.envelope.open_payload`: unpacked, not yet
    validated) for its ``sent`` time, and the opened payload is what is held and handed on, so
    the receiver's :class:`runtime.inbox.Inbox` does not unpack it again. One that is not a msgpack map
    with a finite numeric ``sent`` is passed through untouched, in the same
    drain, ahead of held payloads (the receiver's validation rejects it); it
    draws no random numbers. Every other offered message draws exactly
    :data:`DRAWS_PER_MESSAGE` uniforms from the link's stream, whatever the
    model in force and whether or not it is dropped, in this order::

        u0 Bernoulli loss    u1 Gilbert-Elliott transition   u2 Gilbert-Elliott loss
        u3 duplication       u4 delay of the message         u5 delay of the copy

    so the k-th message on a link always gets doubles 6k..6k+5 of its stream,
    and switching a fault on in a window leaves the pattern elsewhere as it was.
    Then, with the link model in force at ``sent``:

    1. if the Gilbert-Elliott model is set, the chain steps once (bad->good with
       probability p_bg, good->bad with p_gb; it steps even for messages
       dropped below, since the channel's state does not depend on them);
    2. dropped, reason ``"partition"``, if a partition cuts the link at ``sent``;
    3. dropped, reason ``"loss"``, if u0 < loss;
    4. dropped, reason ``"burst"``, if u2 < the loss probability of the chain's state;
    5. otherwise held until ``sent + delay`` (``sent`` without a delay model), and
       if u3 < duplicate a copy is held too, until ``sent + delay(u5)``.

    :meth:`drain` returns every held payload that is due by the receiver's clock,
    in due-time order (ties: arrival order, the copy after its original).
    """

    def __init__(self, inner: Subscription, faults: NetworkFaults, *, sender: int, receiver: int,
                 seed: int, clock: Callable[[], float]) -> None:
        self.key = inner.key
        self.inner = inner
        self.sender = sender
        self.receiver = receiver
        self._clock = clock
        self._active = faults.enabled
        j, i = sender, receiver
        # Only what can touch this link, newest rule first, so a message costs a few comparisons.
        self._rules = [(r.window, r.model) for r in reversed(faults.rules)
                       if r.links is None or (j, i) in r.links]
        self._cuts = [p.window for p in faults.partitions if p.separates(j, i)]
        self._rng = link_rng(seed, j, i)
        self._draws: list[float] = []
        self._next = 0
        self._bad = False
        self._held: list[tuple[float, int, bytes, bool]] = []
        self._arrivals = 0
        self.offered = 0
        self.delivered = 0
        self.dropped: Counter[str] = Counter()
        self.delayed = 0
        self.duplicated = 0
        self.unparsed = 0

    @property
    def link(self) -> str:
        return f"{self.sender}->{self.receiver}"

    @property
    def held(self) -> int:
        """Payloads waiting for their due time."""
        return len(self._held)

    def _model(self, t: float) -> LinkModel:
        for window, model in self._rules:
            if window is None or window[0] <= t < window[1]:
                return model
        return _NO_FAULT

    def _hold(self, due: float, payload: bytes, delayed: bool) -> None:
        heapq.heappush(self._held, (due, self._arrivals, payload, delayed))
        self._arrivals += 1

    def _offer(self, raw: bytes) -> None:
        self.offered += 1
        payload = open_payload(raw)  # unpacked once: the receiver's Inbox validates this same map
        sent = payload.sent
        if sent is None:
            self.unparsed += 1
            self._hold(-math.inf, payload, False)
            return
        k = self._next
        if k == len(self._draws):
            self._draws = self._rng.random(DRAWS_PER_MESSAGE * _BLOCK).tolist()
            k = 0
        u = self._draws
        self._next = k + DRAWS_PER_MESSAGE
        model = self._model(sent)
        ge = model.burst
        if ge is not None:
            if self._bad:
                self._bad = not u[k + 1] < ge.p_bg
            else:
                self._bad = u[k + 1] < ge.p_gb
        if self._cuts and any(w[0] <= sent < w[1] for w in self._cuts):
            self.dropped["partition"] += 1
            return
        if u[k] < model.loss:
            self.dropped["loss"] += 1
            return
        if ge is not None and u[k + 2] < (ge.loss_bad if self._bad else ge.loss_good):
            self.dropped["burst"] += 1
            return
        delay = model.delay
        d = delay.sample(u[k + 4]) if delay is not None else 0.0
        self._hold(sent + d, payload, d > 0.0)
        if u[k + 3] < model.duplicate:
            self.duplicated += 1
            d = delay.sample(u[k + 5]) if delay is not None else 0.0
            self._hold(sent + d, payload, d > 0.0)

    def drain(self) -> list[bytes]:
        """Every payload due by now (the clock's mission time), oldest due time first. Never blocks."""
        payloads = self.inner.drain()
        if not self._active:
            self.offered += len(payloads)
            self.delivered += len(payloads)
            return payloads
        for payload in payloads:
            self._offer(payload)
        horizon = self._clock() + _SLACK
        held = self._held
        out: list[bytes] = []
        while held and held[0][0] <= horizon:
            _, _, payload, delayed = heapq.heappop(held)
            out.append(payload)
            self.delayed += delayed
        self.delivered += len(out)
        return out

    def stats(self) -> dict[str, Any]:
        """Cumulative counters of this link."""
        return {
            "link": self.link, "offered": self.offered, "delivered": self.delivered,
            "dropped": {r: self.dropped[r] for r in DROP_REASONS}, "delayed": self.delayed,
            "duplicated": self.duplicated, "held": self.held, "unparsed": self.unparsed,
        }

    def close(self) -> None:
        self._held.clear()
        self.inner.close()


class FaultyTransport:
    """Robot ``receiver``'s view of the network: ``inner`` with the faults of its incoming links.

    ``sender_of`` maps a subscribed key to the sending robot (see :func:`est_sender`);
    keys it maps to None are not faulted. ``clock`` returns the receiver's mission
    time [s]. Publishing is untouched: faults live on the receiving end of a link.
    """

    def __init__(self, inner: PubSub, faults: NetworkFaults, *, receiver: int, seed: int,
                 clock: Callable[[], float], sender_of: Callable[[str], int | None]) -> None:
        self.inner = inner
        self.faults = faults
        self.receiver = receiver
        self.seed = seed
        self.clock = clock
        self.sender_of = sender_of
        self.links: list[FaultySubscription] = []

    def publish(self, key: str, payload: bytes) -> None:
        self.inner.publish(key, payload)

    def declare(self, key: str) -> None:
        declare = getattr(self.inner, "declare", None)
        if declare is not None:
            declare(key)

    def subscribe(self, key: str) -> Subscription:
        inner = self.inner.subscribe(key)
        sender = self.sender_of(key)
        if sender is None:
            return inner
        sub = FaultySubscription(inner, self.faults, sender=sender, receiver=self.receiver,
                                 seed=self.seed, clock=self.clock)
        self.links.append(sub)
        return sub

    def link_stats(self) -> dict[str, dict[str, Any]]:
        """Counters per incoming link, keyed ``"j->i"`` (summed if a link was subscribed twice)."""
        out: dict[str, dict[str, Any]] = {}
        for sub in self.links:
            s = sub.stats()
            prev = out.get(sub.link)
            if prev is not None:
                s = {k: (v if k == "link" else
                         {r: v[r] + prev[k][r] for r in DROP_REASONS} if k == "dropped" else v + prev[k])
                     for k, v in s.items()}
            out[sub.link] = s
        return out

    def close(self) -> None:
        self.inner.close()


def est_sender(fleet: str) -> Callable[[str], int | None]:
    """A ``sender_of`` for :class:`FaultyTransport`: robot j for j's estimate key, else None."""
    prefix = est_key(fleet, 0).removesuffix("0")

    def sender_of(key: str) -> int | None:
        rest = key.removeprefix(prefix)
        return int(rest) if rest != key and rest.isdigit() else None

    return sender_of


# ----------------------------------------------------------------------------- reporting


def _segments(windows: Iterable[Window], duration: float) -> list[tuple[float, float]]:
    cuts = {0.0, duration}
    for w in windows:
        cuts.update(t for t in w if 0.0 < t < duration)
    ts = sorted(cuts)
    return list(zip(ts[:-1], ts[1:], strict=True))


def measured_vs_configured(stats: Mapping[str, Mapping[str, Any]], faults: NetworkFaults,
                           duration: float) -> dict[str, dict[str, float]]:
    """Per link, the measured fault rates next to the configured ones over [0, duration] [s].

    ``stats`` is :meth:`FaultyTransport.link_stats` (or several merged). Expected
    values are time averages of the models in force, which is what periodic
    traffic measures: ``partition`` is the fraction of messages cut; ``loss``
    (Bernoulli and burst together, the stationary 1 - (1-p)(1-q)) is taken over
    the messages not cut; ``duplicate`` over the messages not dropped. Burst loss
    over a window much shorter than the chain's mixing time will not match its
    stationary value. NaN where nothing was offered.
    """
    out: dict[str, dict[str, float]] = {}
    for name, s in stats.items():
        j, i = (int(v) for v in name.split("->"))
        up_time = cut_time = loss_w = dup_w = 0.0
        for t0, t1 in _segments(faults.windows(j, i), duration):
            tm = 0.5 * (t0 + t1)
            if faults.cut(j, i, tm):
                cut_time += t1 - t0
                continue
            model = faults.model_at(j, i, tm)
            up_time += t1 - t0
            loss_w += (t1 - t0) * model.expected_loss
            dup_w += (t1 - t0) * model.duplicate * (1.0 - model.expected_loss)
        dropped = s["dropped"]
        timed = s["offered"] - s.get("unparsed", 0)
        up = timed - dropped["partition"]
        passed = up - dropped["loss"] - dropped["burst"]
        nan = math.nan
        out[name] = {
            "offered": float(s["offered"]),
            "measured_partition": dropped["partition"] / timed if timed else nan,
            "expected_partition": cut_time / duration if duration > 0 else nan,
            "measured_loss": (dropped["loss"] + dropped["burst"]) / up if up else nan,
            "expected_loss": loss_w / up_time if up_time else nan,
            "measured_duplicate": s["duplicated"] / passed if passed else nan,
            "expected_duplicate": dup_w / (up_time - loss_w) if up_time - loss_w > 0 else nan,
        }
    return out


def merge_link_stats(parts: list[Mapping[str, Mapping[str, Any]]]) -> dict[str, dict[str, Any]]:
    """Sum link counters from several processes of the same robots (e.g. before and after a restart)."""
    out: dict[str, dict[str, Any]] = {}
    for part in parts:
        for name, s in part.items():
            prev = out.get(name)
            if prev is None:
                out[name] = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in s.items()}
                continue
            for k, v in s.items():
                if k == "link":
                    continue
                if isinstance(v, Mapping):
                    for r, c in v.items():
                        prev[k][r] = prev[k].get(r, 0) + c
                else:
                    prev[k] = prev.get(k, 0) + v
    return out


def network_summary(stats: Mapping[str, Mapping[str, Any]], faults: NetworkFaults | None,
                    duration: float) -> dict[str, Any]:
    """The ``network`` section of summary.json: totals, and measured against configured rates."""
    dropped = {r: sum(int(s["dropped"].get(r, 0)) for s in stats.values()) for r in DROP_REASONS}
    offered = sum(int(s["offered"]) for s in stats.values())
    out: dict[str, Any] = {
        "faults": bool(faults is not None and faults.enabled),
        "offered": offered,
        "delivered": sum(int(s["delivered"]) for s in stats.values()),
        "dropped": dropped,
        "duplicated": sum(int(s["duplicated"]) for s in stats.values()),
        "delayed": sum(int(s["delayed"]) for s in stats.values()),
        "measured_loss": (dropped["loss"] + dropped["burst"]) / offered if offered else None,
    }
    if faults is not None and faults.enabled and stats:
        links = measured_vs_configured(stats, faults, duration)
        out["links"] = links
        exp = [v["expected_loss"] for v in links.values() if math.isfinite(v["expected_loss"])]
        out["configured_loss"] = float(sum(exp) / len(exp)) if exp else None
    else:
        out["configured_loss"] = 0.0 if faults is not None else None
    return out
