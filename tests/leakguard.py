"""What a test may not leave behind: child processes, threads, asyncio tasks.

``tests/conftest.py`` takes a :func:`snapshot` before every test and calls :func:`leaks`
after it. What counts:

- **processes**: children of the test process that are still running (zombies do not
  count; they are reaped). The test process is made a child subreaper
  (``PR_SET_CHILD_SUBREAPER``), so a robot agent orphaned by a killed launcher is
  reparented to it and counted too, instead of vanishing under init;
- **threads**: Python threads, and native threads other than Zenoh's runtime pools.
  Zenoh starts its pools (threads named ``acc-N``, ``app-N``, ``net-N``, ``rx-N``,
  ``tx-N``) once per process, on the first session, and reuses them for every later
  session, so they are process-wide, not a test's: opening a router and a client and
  closing both leaves exactly those (measured: 3 ``net``, 2 ``acc``, 2 ``app``, 2 ``rx``,
  1 ``tx``). foxglove-sdk (the live view) likewise keeps one tokio runtime per process
  (2 ``tokio-rt-worker`` threads, measured the same after 1 and after 3 servers started
  and stopped);
- Python's and Dask's own process-wide helpers are not a test's either: the
  multiprocessing resource tracker (a child process) and distributed's offload thread;
- **asyncio tasks**: tasks still pending when an event loop run by ``asyncio.Runner``
  (``asyncio.run``, pytest-asyncio's loops) closes, which the runner would otherwise
  cancel silently.

Leftovers get a bounded grace period to finish (threads are joined, processes polled),
so a test that has just asked something to stop is not blamed for its last instants.
"""

from __future__ import annotations

import asyncio
import asyncio.runners
import ctypes
import os
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

ZENOH_POOL = re.compile(r"^((acc|app|net|rx|tx)-\d+|tokio-rt-worker)$")
"""Names of the process-wide native runtime threads: Zenoh's pools and foxglove-sdk's tokio runtime."""
PROCESS_WIDE_THREADS = re.compile(r"^Dask-Offload_\d+$")
"""Python threads of process-wide pools: distributed's offload executor (one thread,
module-level, started on its first use and never stopped)."""
PROCESS_WIDE_CHILDREN = ("multiprocessing.resource_tracker",)
"""Commands of process-wide helpers: multiprocessing's resource tracker (one per process,
started by the first spawned worker pool, left running for every later one)."""

_PR_SET_CHILD_SUBREAPER = 36


def become_subreaper() -> bool:
    """Make this process the reaper of its orphaned descendants (Linux); False if not possible."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


# -- asyncio tasks left to the runner -------------------------------------------------

_left_tasks: list[str] = []
_original_cancel_all: Callable[[asyncio.AbstractEventLoop], None] | None = None


def _describe(task: asyncio.Task[Any]) -> str:
    coro = task.get_coro()
    name = getattr(coro, "__qualname__", None) or repr(coro)
    return f"task {task.get_name()} ({name})"


def watch_runner_tasks() -> None:
    """Record the tasks an ``asyncio.Runner`` finds still pending when it closes its loop."""
    global _original_cancel_all
    if _original_cancel_all is not None:
        return
    original = asyncio.runners._cancel_all_tasks  # type: ignore[attr-defined]
    _original_cancel_all = original

    def recording(loop: asyncio.AbstractEventLoop) -> None:
        _left_tasks.extend(_describe(t) for t in asyncio.all_tasks(loop) if not t.done())
        original(loop)

    asyncio.runners._cancel_all_tasks = recording  # type: ignore[attr-defined]


# -- threads and processes ------------------------------------------------------------


def native_threads() -> dict[int, str]:
    """Thread id -> name of every native thread of this process."""
    out: dict[int, str] = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/comm") as f:
                out[int(tid)] = f.read().strip()
        except OSError:
            pass
    return out


def _stat(pid: int) -> str | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[-1].split()[0]
    except OSError:
        return None


def children() -> set[int]:
    """PIDs of this process's children (any thread's), zombies included."""
    out: set[int] = set()
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/children") as f:
                out.update(int(p) for p in f.read().split())
        except OSError:
            pass
    return out


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace").strip()[:200]
    except OSError:
        return "?"


def _reap(pid: int) -> None:
    try:
        os.waitpid(pid, os.WNOHANG)
    except ChildProcessError:
        pass


@dataclass(frozen=True)
class Snapshot:
    threads: frozenset[threading.Thread]
    native: frozenset[int]
    children: frozenset[int]


def snapshot() -> Snapshot:
    _left_tasks.clear()
    return Snapshot(frozenset(threading.enumerate()), frozenset(native_threads()), frozenset(children()))


def leaks(before: Snapshot, grace: float = 10.0) -> list[str]:
    """What was started since ``before`` and is still there after ``grace`` seconds at most."""
    problems = list(dict.fromkeys(_left_tasks))
    problems = [f"{p} was still pending when its event loop closed" for p in problems]
    _left_tasks.clear()
    deadline = time.monotonic() + grace

    for th in set(threading.enumerate()) - before.threads:
        if not isinstance(th, threading._DummyThread):  # a foreign (native) thread cannot be joined
            th.join(timeout=max(0.0, deadline - time.monotonic()))
    pools = native_threads()  # a native pool thread that once called into Python shows as a Dummy thread
    extra_py = [th for th in set(threading.enumerate()) - before.threads
                if th.is_alive() and not PROCESS_WIDE_THREADS.match(th.name)
                and not (isinstance(th, threading._DummyThread) and ZENOH_POOL.match(pools.get(th.native_id or -1, "")))]
    problems += [f"thread {th.name!r} (daemon={th.daemon}) is still running" for th in extra_py]

    def live_children() -> list[int]:
        out = []
        for pid in children() - before.children:
            state = _stat(pid)
            if state == "Z":
                _reap(pid)
            elif state is not None and not any(c in _cmdline(pid) for c in PROCESS_WIDE_CHILDREN):
                out.append(pid)
        return out

    left = live_children()
    while left and time.monotonic() < deadline:
        time.sleep(0.05)  # polling the process table: there is no event for another's exit
        left = live_children()
    problems += [f"child process {pid} is still running: {_cmdline(pid)}" for pid in left]

    def extra_native() -> dict[int, str]:
        return {tid: name for tid, name in native_threads().items()
                if tid not in before.native and not ZENOH_POOL.match(name)}

    if not extra_py:  # a Python thread is a native one too: report it once
        allowed = {th.native_id for th in threading.enumerate() if PROCESS_WIDE_THREADS.match(th.name)}
        native = {t: n for t, n in extra_native().items() if t not in allowed}
        while native and time.monotonic() < deadline:
            time.sleep(0.05)  # an exiting thread leaves the task list a moment after it ends
            native = {t: n for t, n in extra_native().items() if t not in allowed}
        problems += [f"native thread {tid} ({name!r}) is still running" for tid, name in sorted(native.items())]
    return problems
