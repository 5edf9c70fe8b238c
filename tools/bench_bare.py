"""The baseline of ``tools/bench_run.py``: a bare zenoh-python client doing only what a robot's
Zenoh traffic is, with none of the runtime.

    python tools/bench_bare.py ENDPOINT FLEET ID N PERIOD_S STAGGER TICKS PAYLOAD_BYTES

It connects to the hub at ENDPOINT as a client (the runtime's own client config), subscribes to
what an agent of the bidirectional line subscribes to (the estimates of robots ID-1 and ID+1,
the fleet's start and stop keys) with the same ring-channel handlers, declares its estimate and
status publishers, prints ``ready`` and waits for one line on stdin: the start time (Unix
seconds). Then, every PERIOD_S, at the same staggered offset as a robot, it drains its
subscriptions, publishes a PAYLOAD_BYTES estimate (the size of the mission's envelope) and,
every 0.25 s, a small status message; TICKS times, then it exits. Its CPU time is what Zenoh
costs a process at that rate.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv: list[str]) -> int:
    import zenoh

    from runtime import zenohcfg

    endpoint, fleet, rid, n, period, stagger, ticks, size = argv
    rid, n, ticks, size = int(rid), int(n), int(ticks), int(size)
    period, stagger = float(period), float(stagger)
    session = zenoh.open(zenohcfg.client_config([endpoint], timeout_ms=60000, lease_ms=2000))
    keys = [f"fleet/{fleet}/est/{j}" for j in (rid - 1, rid + 1) if 0 <= j < n]
    subs = [session.declare_subscriber(k, zenoh.handlers.RingChannel(64)) for k in keys]
    subs += [session.declare_subscriber(f"fleet/{fleet}/ctl/{w}", zenoh.handlers.RingChannel(4))
             for w in ("start", "stop")]
    est = session.declare_publisher(f"fleet/{fleet}/est/{rid}", congestion_control=zenoh.CongestionControl.DROP,
                                    reliability=zenoh.Reliability.BEST_EFFORT)
    status = session.declare_publisher(f"fleet/{fleet}/status/{rid}",
                                       congestion_control=zenoh.CongestionControl.DROP)
    token = session.liveliness().declare_token(f"fleet/{fleet}/alive/{rid}")
    print("ready", flush=True)
    t0 = float(sys.stdin.readline())
    offset = stagger * period * rid / max(1, n)
    every = max(1, round(0.25 / period))
    payload = bytes(size)
    received = 0
    for k in range(ticks):
        due = t0 + offset + k * period
        left = due - time.time()
        if left > 0:
            time.sleep(left)
        for sub in subs:
            while (s := sub.try_recv()) is not None:
                received += len(s.payload.to_bytes()) > 0
        est.put(payload)
        if k % every == 0:
            status.put(b"\x81\xa1k" + k.to_bytes(4, "little"))
    token.undeclare()
    session.close()
    print(f"received {received}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
