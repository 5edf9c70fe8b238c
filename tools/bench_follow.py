"""CPU time of fleet run --view's follower over a finished run: per frame, and for the whole run.

    python tools/bench_follow.py RUN_DIR [--tree TREE] [--reps 3]

RUN_DIR is a ``fleet run`` directory (its ``robots/robot-<i>.mcap``). The follower
(:class:`runtime.view.RunFollower`) of ``TREE``'s code (default: this checkout; e.g. an older one
from ``git archive REV | tar -x -C TREE``) reads the recordings and builds the scene of the run's
ticks, handing the frames to a stand-in for the live server (no server, no client):

- a follower with ``_draw`` (one frame per poll, the newest ready tick): every tick the scene keeps
  (every ``scene_every(N)``-th) drawn, one call each, as when the view is never behind;
- an older follower (no ``_draw``): ``step(final=True)``, which handles every tick (decoded and
  given to ``observe``) and builds the scene of every kept one.

Prints the process CPU time of each repetition, in total and per frame.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


class _Collect:
    errors: list[str] = []

    def __init__(self) -> None:
        self.frames = 0

    def offer(self, t: float, items: list[Any]) -> bool:
        self.frames += 1
        return True


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path)
    p.add_argument("--tree", type=Path, default=ROOT)
    p.add_argument("--reps", type=int, default=3)
    args = p.parse_args()
    sys.path.insert(0, str(args.tree.resolve()))
    from runtime import missionfile
    from runtime.view import RunFollower

    app, mission = missionfile.load(args.run / "mission.yaml")
    for _rep in range(args.reps):
        live = _Collect()
        f = RunFollower(app, mission, args.run, live, poll=1e6)  # type: ignore[arg-type]  # stepped here
        t0 = time.process_time()
        if hasattr(f, "_draw"):
            f._read()
            ks = sorted(f.ticks)
            for k in ks:
                if k % f.sink.every == 0:
                    before = {i: (k - 1, d) for i, d in f.ticks.get(k - 1, {}).items()}
                    f._draw(k, f.ticks[k], before)
            how = "_draw of every kept tick"
        else:
            f.step(final=True)
            how = "step(final=True)"
        cpu = time.process_time() - t0
        f._stop.set()
        print(f"{args.tree.name}: {how}: {live.frames} frames, {cpu:.3f} s CPU, {1e3 * cpu / max(1, live.frames):.2f} ms "
              "per frame", flush=True)


if __name__ == "__main__":
    main()
