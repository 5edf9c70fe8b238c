"""What the network-fault layer costs per message, against the same traffic without faults.

A receiver drains 20 000 estimates of one sender, 50 at a time, through a
``FaultyTransport`` on a ``MemoryBus``: once with no fault, once with loss, Gilbert-Elliott
bursts, duplication, a normal delay, a timed link rule and a partition (none of the timed
ones in force, so that only the look-ups cost). Prints µs per message, min and median over
``--repeat`` runs, interleaved.

    python tools/bench_faults.py --repeat 5
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from runtime.envelope import encode
from runtime.faults import (
    Delay,
    FaultyTransport,
    GilbertElliott,
    LinkModel,
    LinkRule,
    NetworkFaults,
    Partition,
    est_sender,
)
from runtime.keys import est_key
from runtime.transport.memory import MemoryBus

FLEET = "f"
T = 0.1


def cost(faults: NetworkFaults, payloads: list[bytes]) -> float:
    """Seconds of wall time per message drained."""
    bus = MemoryBus(depth=1 << 16)
    now = [1e9]
    tx = FaultyTransport(bus, faults, receiver=1, seed=7, clock=lambda: now[0], sender_of=est_sender(FLEET))
    sub = tx.subscribe(est_key(FLEET, 0))
    t0 = time.perf_counter()
    for k in range(0, len(payloads), 50):
        for p in payloads[k:k + 50]:
            bus.publish(est_key(FLEET, 0), p)
        sub.drain()
    return (time.perf_counter() - t0) / len(payloads)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--messages", type=int, default=20_000)
    args = ap.parse_args(argv)
    model = LinkModel(loss=0.1, burst=GilbertElliott(0.05, 0.3), duplicate=0.05, delay=Delay(0.05, 0.05, "normal"))
    faulted = NetworkFaults((LinkRule(model), LinkRule(LinkModel(), window=(1e6, 2e6))),
                            (Partition((1e6, 2e6), (frozenset({0}),)),))
    payloads = [encode(FLEET, 0, 1, k, k * T, np.zeros((5, 2)), sent=k * T) for k in range(args.messages)]
    runs: dict[str, list[float]] = {"no fault": [], "faulted": []}
    for _ in range(args.repeat):
        runs["no fault"].append(cost(NetworkFaults(), payloads))
        runs["faulted"].append(cost(faulted, payloads))
    print(f"{args.messages} messages, {args.repeat} runs interleaved\n")
    print("| traffic | µs per message, min | median |")
    print("|---|---|---|")
    for name, v in runs.items():
        print(f"| {name} | {min(v) * 1e6:.2f} | {statistics.median(v) * 1e6:.2f} |")
    extra = [f - b for f, b in zip(runs["faulted"], runs["no fault"], strict=True)]
    print(f"| the faults' own cost (paired) | {min(extra) * 1e6:.2f} | {statistics.median(extra) * 1e6:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
