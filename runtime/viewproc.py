"""The live view of ``fleet run --view`` as a process of its own: ``python -m runtime.viewproc SPEC_JSON``.

The view (following the robots' recordings, building the scene, the Foxglove WebSocket
server: :class:`runtime.view.RunFollower` and :class:`runtime.view.LiveServer`) costs CPU in
proportion to the fleet, and on a machine the robots saturate that CPU is taken from them: in
the launcher process, at 20 robots on 2 cores, it raised the robots' p99 tick lateness from 9 to
22 ms (docs/benchmarks.md, "Live view"). So it runs in a child process, in a session of its own
(its own autogroup, see :func:`lower_priority`), at a low priority: a robot that wakes up is run
before it, and on a saturated machine it gets a small share of the CPU. It also builds at most
one frame per poll of the recordings (:class:`runtime.view.RunFollower`), and its niceness and
the CPU time it used are said in the run's last line ``view: ...``.

The child starts its server at the launcher's priority (before any robot runs), prints one JSON
line on stdout (``{"port": P}``, or ``{"error": ...}``), then lowers the priority of all its
threads and reads commands, one JSON line each, on stdin:

- ``{"follow": {"mission": PATH, "run_dir": PATH, "options": {...}}}``: follow that run;
- ``{"events": [...]}``: fault events, shown as they come;
- ``{"close": true}``, or the end of stdin: the run is over; back at the usual priority
  (:func:`restore_priority`) draw the last tick, close the server and print
  ``{"stats": {...}}`` (frames offered, served, dropped, ticks passed over, errors, the niceness
  obtained, CPU time), then exit.

When the launcher exits however it exits (kill -9 included) the kernel closes the pipe, and on
Linux also sends the child SIGTERM (``PR_SET_PDEATHSIG``): the view goes with the run.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

from runtime.errors import FleetError
from runtime.hubproc import parent_death_signal, set_autogroup_nice

VIEW_NICE = 10
"""The niceness the view asks for by default (``fleet run --view-nice``): a weight of 110 against a
robot's 1024 (the kernel's table ``sched_prio_to_weight``), so that a robot that wakes up is run
before it, yet a view on a machine others keep busy still draws a few frames a second. 19 (weight
15, and SCHED_IDLE) starved it: 3 frames of 101 at 20 robots (docs/benchmarks.md, "Live view")."""


def lower_priority(nice: int = VIEW_NICE) -> dict[str, Any]:
    """Run every thread of this process only when the CPU is not wanted by others; what was obtained.

    Three levers, each best effort:

    - the autogroup: with the kernel's autogroup scheduling (on by default on desktop and server
      Linux; ``/proc/sys/kernel/sched_autogroup_enabled``) the CPU is first shared equally between
      sessions, whatever the niceness of their processes; a process's own niceness only counts
      against the other processes of its session. This process is alone in its session
      (``start_new_session``), and its autogroup is given the niceness ``nice``
      (``/proc/self/autogroup``), as :func:`runtime.hubproc.raise_priority` does the other way round
      for the hub;
    - each thread's niceness (without autogroups, e.g. in a cgroup of its own, that is what counts);
    - at ``nice`` 19, each thread's policy ``SCHED_IDLE``: a robot that wakes up preempts it at once.

    Niceness and policy are per thread on Linux: every thread that exists now is changed, and the
    threads started later inherit them.
    """
    got: dict[str, Any] = {"asked": nice, "autogroup": None, "nice": None, "idle": False}
    if nice <= 0:
        return got
    if set_autogroup_nice(nice):
        got["autogroup"] = nice
    for tid in _thread_ids():
        with contextlib.suppress(OSError, AttributeError):
            os.setpriority(os.PRIO_PROCESS, tid, nice)
            got["nice"] = nice
        if nice >= 19:
            with contextlib.suppress(OSError, AttributeError):
                os.sched_setscheduler(tid, os.SCHED_IDLE, os.sched_param(0))
                got["idle"] = True
    return got


def _thread_ids() -> list[int]:
    """This process's threads (0, the calling thread, where /proc cannot say)."""
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def restore_priority() -> None:
    """Back to the usual priority, as far as the kernel lets an unprivileged process (the autogroup's
    niceness always; the threads' only with CAP_SYS_NICE or a permissive RLIMIT_NICE)."""
    set_autogroup_nice(0)
    for tid in _thread_ids():
        with contextlib.suppress(OSError, AttributeError):
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        with contextlib.suppress(OSError, AttributeError):
            os.setpriority(os.PRIO_PROCESS, tid, 0)


def _say(obj: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(obj, default=str) + "\n")
    sys.stdout.flush()


def main(argv: list[str]) -> int:
    parent_death_signal(signal.SIGTERM)
    spec = json.loads(argv[0])
    if os.getppid() != int(spec.get("parent", os.getppid())):
        return 0  # the launcher died before we could ask to follow it
    from runtime import missionfile
    from runtime.view import LiveServer, RunFollower

    t_cpu = time.process_time()
    if spec.get("preload"):  # the application's modules, imported before the robots run
        with contextlib.suppress(Exception):
            missionfile.load(spec["preload"])
    try:
        live = LiveServer(int(spec["port"]), spec["host"], name=spec["name"],
                          queue_size=int(spec.get("queue_size", 64)), backlog=int(spec.get("backlog", 1024)))
    except FleetError as exc:
        _say({"error": str(exc)})
        return 1
    priority = lower_priority(int(spec.get("nice", VIEW_NICE)))
    _say({"port": live.port})
    follower: RunFollower | None = None
    events: list[dict[str, Any]] = []
    errors: list[str] = []
    for line in sys.stdin:
        try:
            cmd = json.loads(line)
            if "follow" in cmd and follower is None:
                f = cmd["follow"]
                app, mission = missionfile.load(f["mission"])
                follower = RunFollower(app, mission, Path(f["run_dir"]), live, events=lambda: events,
                                       poll=float(spec.get("poll", 0.1)), **f.get("options", {}))
            elif "events" in cmd:
                events.extend(cmd["events"])
            elif "close" in cmd:
                break
        except Exception as exc:  # the view must never take the run down: say it at the end
            if len(errors) < 3:
                errors.append(f"{type(exc).__name__}: {exc}")
    # The run is over: the last tick and the server's shutdown at the usual priority, so that
    # a busy machine does not keep the end of the run waiting for the view.
    restore_priority()
    if follower is not None:
        follower.close()
    live.close()
    stats: dict[str, Any] = {**live.stats(), **(follower.stats() if follower is not None else {}),
                             "errors": errors + live.errors, "priority": priority,
                             "cpu_s": time.process_time() - t_cpu}
    _say({"stats": stats})
    return 0


class ViewProcess:
    """The launcher's side of the view's child process; what ``fleet run --view`` gives the launcher.

    Parameters
    ----------
    port, host, name : as for :class:`runtime.view.LiveServer`
    preload : path, optional
        A mission file whose application the child imports while it starts.
    nice : int
        The niceness the child asks for (:func:`lower_priority`).
    poll : float
        The follower's poll period [s]: at most ``1 / poll`` frames per wall second.
    """

    def __init__(self, port: int, host: str = "127.0.0.1", *, name: str = "fleet", preload: Path | None = None,
                 nice: int = VIEW_NICE, poll: float = 0.1, queue_size: int = 64, backlog: int = 1024,
                 timeout: float = 60.0) -> None:
        spec = {"parent": os.getpid(), "port": port, "host": host, "name": name, "nice": nice, "poll": poll,
                "queue_size": queue_size, "backlog": backlog, "preload": str(preload) if preload else None}
        self.host = host
        self.poll = poll
        self.proc = subprocess.Popen([sys.executable, "-P", "-m", "runtime.viewproc", json.dumps(spec)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, start_new_session=True)
        assert self.proc.stdin is not None
        assert self.proc.stdout is not None
        self._out = self.proc.stdout.fileno()
        self._in = self.proc.stdin.fileno()
        self._buf = b""
        self._pending = b""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.stats: dict[str, Any] | None = None
        """What the child said at its end (None: it did not)."""
        self.errors: list[str] = []
        info = self._line(timeout)
        if info is None or "error" in info:
            self.kill()
            raise FleetError(info["error"] if info else f"--view: the view's process did not start within {timeout:g} s")
        self.port = int(info["port"])
        os.set_blocking(self._in, False)  # the launcher never waits for the view

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _line(self, timeout: float) -> dict[str, Any] | None:
        deadline = time.monotonic() + timeout
        while b"\n" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._out], [], [], min(left, 0.1))[0] and self.proc.poll() is not None:
                return None
            if select.select([self._out], [], [], 0)[0]:
                chunk = os.read(self._out, 65536)
                if not chunk:
                    return None
                self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        try:
            out = json.loads(line)
        except ValueError:
            return None
        return out if isinstance(out, dict) else None

    def _send(self, obj: dict[str, Any] | None = None) -> bool:
        """Queue one command and write what the pipe takes now; False: the child is gone."""
        with self._lock:
            if obj is not None:
                self._pending += json.dumps(obj, default=str).encode() + b"\n"
            try:
                while self._pending:
                    n = os.write(self._in, self._pending)
                    self._pending = self._pending[n:]
            except BlockingIOError:
                pass  # the child is behind: the rest goes at the next call
            except (BrokenPipeError, OSError):
                self._pending = b""
                return False
            return True

    def follow(self, mission_file: Path, run_dir: Path, *, events: Callable[[], list[dict[str, Any]]] | None = None,
               **options: Any) -> ViewProcess:
        """Have the child follow the run in ``run_dir``; ``events()`` is polled for new fault events."""
        self._send({"follow": {"mission": str(mission_file), "run_dir": str(run_dir), "options": options}})
        if events is not None:
            self._thread = threading.Thread(target=self._forward, args=(events,), name="fleet-view-events", daemon=True)
            self._thread.start()
        return self

    def _forward(self, events: Callable[[], list[dict[str, Any]]]) -> None:
        sent: Counter[str] = Counter()
        while True:
            stop = self._stop.wait(self.poll)
            with contextlib.suppress(Exception):  # a list changing under us: the next round sees it
                now = Counter(json.dumps(e, sort_keys=True, default=str) for e in events())
                new = now - sent
                if new:
                    sent += new
                    self._send({"events": [json.loads(e) for e in new.elements()]})
                elif self._pending:
                    self._send()
            if stop:
                return

    def close(self, timeout: float = 20.0) -> None:
        """Ask the child to finish (it has a few seconds to close its server), collect what it
        says, make sure it is gone. Idempotent."""
        if self.proc.poll() is None and self.stats is None:
            if self._thread is not None:
                self._stop.set()
                self._thread.join(timeout=2.0)
            deadline = time.monotonic() + 2.0
            self._send({"close": True})
            while self._pending and time.monotonic() < deadline and self._send():
                time.sleep(0.01)
            with contextlib.suppress(OSError):
                self.proc.stdin.close()  # type: ignore[union-attr]  # end of stdin: close too
            while self.stats is None:
                got = self._line(max(0.0, timeout - 2.0))
                if got is None:
                    break
                if "stats" in got:
                    self.stats = got["stats"]
            if self.stats is None:
                self.errors.append(f"the view's process did not say what it served within {timeout:g} s; it was killed")
            else:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    self.proc.wait(timeout=3.0)  # it exits once it has said it
        self.kill()

    def kill(self) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.terminate()
            try:
                self.proc.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    self.proc.kill()
                self.proc.wait(timeout=5.0)
        for f in (self.proc.stdin, self.proc.stdout):
            with contextlib.suppress(OSError):
                if f is not None:
                    f.close()

    def summary(self) -> str:
        """The line ``view: ...`` of the run's end (see :func:`runtime.view.summary_line`)."""
        from runtime.view import summary_line

        if self.stats is None:
            return "view: " + "; ".join(self.errors or ["its process ended without saying what it served"]) \
                + " (frames served unknown)"
        return summary_line(self.stats, self.poll)


if __name__ == "__main__":
    sys.stdout.flush()
    code = main(sys.argv[1:])
    sys.stdout.flush()
    os._exit(code)
