"""Latest accepted message per sender, with reject counters.

Both hosts (the lockstep simulator and the agent process) feed every received
payload through one :class:`Inbox`, so validation, the replay and staleness rules,
the selection rule and the counters are the same everywhere (docs/protocol.md,
section 5).
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass, field

from runtime import envelope
from runtime.envelope import Envelope, Reject

FUTURE_TICKS = 4
"""An estimate for a tick more than this many ticks after the receiver's is rejected (``future``)."""


def max_age_ticks(max_age: float, sample_time: float) -> int | None:
    """``max_age`` [s] as a whole number of ticks: floor(max_age / T + 1e-9); None if unbounded."""
    if not math.isfinite(max_age):
        return None
    return int(math.floor(max_age / sample_time + 1e-9))


@dataclass
class Inbox:
    fleet: str
    n_senders: int
    shape: tuple[int, ...]
    latest: dict[int, Envelope] = field(default_factory=dict)
    key: bytes | None = field(default=None, repr=False)
    """The fleet key: when set, only messages with a valid HMAC tag are accepted."""
    history: int = 4
    """How many recent envelopes are kept per sender, so a tick can pick the one for its tick."""
    run: int = 0
    """The run id: an envelope of another run is a replay."""
    future_ticks: int = FUTURE_TICKS
    _recent: dict[int, deque[Envelope]] = field(default_factory=dict)
    received: int = 0
    accepted: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    """Messages rejected, by reason: estimates, and the control messages counted with :meth:`count`."""
    per_sender: Counter[int] = field(default_factory=Counter)
    # Per sender: sequence numbers spanned by what was accepted (first..last of the current
    # incarnation plus completed spans of earlier ones) - what should have arrived.
    _span: dict[int, tuple[int, int, int]] = field(default_factory=dict)  # src -> (inc, first, last)
    _done: Counter[int] = field(default_factory=Counter)

    def offer(self, payload: bytes, expected_src: int | None = None, now: int | None = None) -> Envelope | None:
        """Validate a payload; keep it if it is newer than anything accepted from its sender.
        ``now`` is the receiver's tick (for the ``future`` rule). Returns the envelope if kept."""
        self.received += 1
        try:
            env = envelope.decode(payload, fleet=self.fleet, n_senders=self.n_senders, shape=self.shape,
                                  key=self.key)
            if expected_src is not None and env.src != expected_src:
                raise Reject("sender", f"robot {env.src} on robot {expected_src}'s key")
            if env.run != self.run:
                raise Reject("replay", f"run {env.run:x}, not {self.run:x}")
            if now is not None and env.k > now + self.future_ticks:
                raise Reject("future", f"tick {env.k} at our tick {now}")
            last = self.latest.get(env.src)
            if last is not None:
                if last.inc == env.inc and env.seq <= last.seq:
                    raise Reject("stale", f"seq {env.seq} <= {last.seq}")
                if env.k <= last.k:  # what was kept is the newest tick accepted from src
                    raise Reject("stale" if last.inc == env.inc else "replay",
                                 f"tick {env.k} <= {last.k} (incarnation {env.inc:x})")
        except Reject as rej:
            self.rejected[rej.reason] += 1
            return None
        self.latest[env.src] = env
        recent = self._recent.get(env.src)
        if recent is None:
            recent = self._recent[env.src] = deque(maxlen=self.history)
        elif recent and recent[-1].inc != env.inc:
            recent.clear()  # a restarted sender: its old incarnation's estimates are void
        recent.append(env)
        self.accepted += 1
        self.per_sender[env.src] += 1
        span = self._span.get(env.src)
        if span is None or span[0] != env.inc:
            if span is not None:
                self._done[env.src] += span[2] - span[1] + 1
            self._span[env.src] = (env.inc, env.seq, env.seq)
        else:
            self._span[env.src] = (span[0], span[1], env.seq)
        return env

    def count(self, reason: str) -> None:
        """Count a rejected control message (start, stop) under ``reason``."""
        self.rejected[reason] += 1

    def expected(self, src: int) -> int:
        """How many messages ``src`` sent between the first and the last one accepted from it."""
        span = self._span.get(src)
        return self._done[src] + (span[2] - span[1] + 1 if span else 0)

    def fresh(self, senders: tuple[int, ...], now: int, max_age: int | None) -> dict[int, Envelope]:
        """For each sender, its kept envelope with the largest tick ``k <= now``, if ``now - k <= max_age``
        (ticks; None: no bound).

        An estimate for a later tick (its sender already ticked past us) is kept for a later
        tick: using it now would mix two instants in one observer step.
        """
        out: dict[int, Envelope] = {}
        for j in senders:
            recent = self._recent.get(j)
            if not recent:
                continue
            for env in reversed(recent):  # ticks increase along the deque
                if env.k <= now:
                    if max_age is None or now - env.k <= max_age:
                        out[j] = env
                    break
        return out
