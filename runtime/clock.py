"""The clock seam of the robot loop: what a tick waits on.

A :class:`Clock` tells the time (``now()``, seconds on its own timeline) and waits for a
time (``await sleep_until(t)``). The robot loop (:meth:`runtime.host.RobotHost.run`) only
ever uses these two, so the same loop runs on:

- :class:`WallClock`: real time, as a robot process (``fleet run``'s agent) lives it; the
  timeline is Unix time [s] read from the monotonic clock (immune to clock steps), optionally
  shifted by the offset measured against the launcher;
- :class:`LockstepClock`: simulated time shared by many loops in one process (``fleet sim``,
  and tests running real agents in-process). Time advances only when every participant is
  waiting, to the earliest wake-up, so a run is deterministic and takes no real time; ties are
  broken by each participant's ``order``, then by arrival;
- :class:`SteppedClock`: the same lockstep time without an event loop (``fleet sim``): it drives
  the loops itself, resuming each coroutine at its wake-up, with no future, task or callback per
  tick. It serves loops that await nothing but the clock.

Loops that also wait on events (the launcher's loops, an agent's wait for the start) use a
:class:`LoopClock`: the wall clock or the lockstep clock, which adds ``wait(events, until)``
(until one of the :class:`Event` s is set, or the time ``until``) and participants for the
tasks of a TaskGroup (``join``, ``participant``, ``outside``). On the lockstep clock an event
set by a participant wakes its waiter at the same time, before time moves on; so a launcher
and real agents run in one process, deterministically (tests/runtime/test_launcher_loop.py).
"""

from __future__ import annotations

import asyncio
import contextlib
import heapq
import itertools
import math
import time
from collections.abc import Awaitable, Callable, Coroutine, Generator, Sequence
from typing import Any, Protocol, TypeVar

R = TypeVar("R")


class Clock(Protocol):
    def now(self) -> float:
        """The current time [s] on this clock's timeline."""
        ...

    def sleep_until(self, t: float) -> Awaitable[None]:
        """Awaited, return once ``now() >= t`` (at once if it already is)."""
        ...


class Event(asyncio.Event):
    """An :class:`asyncio.Event` a :class:`LoopClock` can wait on (and a plain one for anything else).

    :meth:`set` also tells the lockstep clock's waiters at once (not a loop iteration later), so
    time does not move on between the set and the waiter's wake-up. Like any asyncio event it
    is set on its event loop's thread; from another thread (a transport's callback) use
    :func:`threadsafe_set`.
    """

    def __init__(self) -> None:
        super().__init__()
        self._hooks: list[Callable[[], None]] = []

    def set(self) -> None:
        super().set()
        hooks, self._hooks = self._hooks, []
        for hook in hooks:
            hook()


def threadsafe_set(event: asyncio.Event, loop: asyncio.AbstractEventLoop) -> Callable[[], None]:
    """A callback that sets ``event`` (of ``loop``) from any thread; it never blocks or raises.

    On ``loop``'s own thread (an in-memory transport calls back in its caller's thread) it sets
    the event at once; from another thread (Zenoh's) it hands the set to the loop. A loop that is
    closed already has nobody waiting: the set is dropped.
    """

    def wake() -> None:
        try:
            running: asyncio.AbstractEventLoop | None = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is loop:
            event.set()
            return
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(event.set)

    return wake


class LoopClock(Clock, Protocol):
    """A clock for loops that also wait on events, as tasks of one event loop (the launcher's loops,
    an agent's wait for the start): :class:`WallClock` or :class:`LockstepClock` (or a view of it)."""

    def wait(self, events: Sequence[Event], until: float = math.inf) -> Awaitable[bool]:
        """Awaited, return True once one of ``events`` is set (at once if one is), False at time
        ``until`` if none was (never, for ``until`` = inf)."""
        ...

    def join(self) -> None:
        """One more participant (call before creating its task: see :meth:`participant`)."""
        ...

    def participant(self, aw: Awaitable[R]) -> Coroutine[Any, Any, R]:
        """Await ``aw`` as the participant that has just :meth:`join` ed; leave when it ends."""
        ...

    def outside(self, aw: Awaitable[R]) -> Awaitable[R]:
        """Await ``aw``, a wait on the world outside this clock (a thread, a process, the other
        participants' end), without holding the clock's time back meanwhile."""
        ...


class WallClock:
    """Unix time [s] from the event loop's monotonic clock, plus ``offset_s`` (e.g. the launcher's
    clock offset, so that deadlines are read on the launcher's clock). A :class:`LoopClock`; real
    time needs no participants, so ``join``, ``participant`` and ``outside`` only await."""

    def __init__(self, offset_s: float = 0.0) -> None:
        self._loop = asyncio.get_running_loop()
        self._base = time.time_ns() * 1e-9 + offset_s - self._loop.time()

    def now(self) -> float:
        return self._base + self._loop.time()

    async def sleep_until(self, t: float) -> None:
        delay = t - self.now()
        if delay > 0:
            await asyncio.sleep(delay)

    async def wait(self, events: Sequence[Event], until: float = math.inf) -> bool:
        if any(e.is_set() for e in events):
            return True
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()

        def woken(_: object = None) -> None:
            if not fut.done():
                fut.set_result(None)

        ours = [e for e in events if isinstance(e, Event)]  # woken by their set(): no task per wait
        helpers = [asyncio.ensure_future(e.wait()) for e in events if not isinstance(e, Event)]
        for e in ours:
            e._hooks.append(woken)
        for h in helpers:
            h.add_done_callback(woken)
        try:
            async with asyncio.timeout(None if until == math.inf else max(0.0, until - self.now())):
                await fut
        except TimeoutError:
            pass
        finally:
            for e in ours:
                with contextlib.suppress(ValueError):
                    e._hooks.remove(woken)
            for h in helpers:
                h.cancel()
        return any(e.is_set() for e in events)

    def join(self) -> None:
        pass

    async def participant(self, aw: Awaitable[R]) -> R:
        return await aw

    async def outside(self, aw: Awaitable[R]) -> R:
        return await aw


class LockstepClock:
    """Simulated time for several loops of one event loop, advanced only when all of them wait.

    Every loop that uses the clock is a participant: :meth:`join` it before it first waits
    (synchronously, before the scheduler can see the others all waiting) and :meth:`leave` it
    when it ends; :meth:`participant` does both around a task. While any participant runs, time
    stands still; once every participant waits in :meth:`sleep_until` (or :meth:`view`'s), the
    earliest wake-up (by time, then ``order``, then arrival) is woken and ``now()`` jumps to it.
    A participant in :meth:`wait` waits too: until one of its :class:`Event` s is set (by another
    participant: it runs again at the same time) or its ``until`` comes (never, for inf: if every
    participant waits forever, time stands still).
    """

    def __init__(self, start: float = 0.0) -> None:
        self._now = start
        self._active = 0
        self._waiting: list[tuple[float, int, int, asyncio.Future[None]]] = []
        self._seq = itertools.count()

    def now(self) -> float:
        return self._now

    def join(self) -> None:
        self._active += 1

    def leave(self) -> None:
        self._active -= 1
        self._advance()

    async def sleep_until(self, t: float, order: int = 0) -> None:
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        heapq.heappush(self._waiting, (t, order, next(self._seq), fut))
        self._advance()
        try:
            await fut
        except asyncio.CancelledError:
            # A cancelled sleeper no longer waits: let the others go on.
            self._waiting = [w for w in self._waiting if w[3] is not fut]
            heapq.heapify(self._waiting)
            raise

    async def wait(self, events: Sequence[Event], until: float = math.inf, order: int = 0) -> bool:
        if any(e.is_set() for e in events):
            return True
        if not all(isinstance(e, Event) for e in events):
            raise TypeError("a LockstepClock waits on runtime.clock.Event s only (a plain asyncio.Event "
                            "would wake its waiter only after time moved on)")
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()

        def woken() -> None:  # in Event.set: the waiter runs again before time moves on
            if not fut.done():
                self._drop(fut)
                fut.set_result(None)

        for e in events:
            e._hooks.append(woken)
        heapq.heappush(self._waiting, (until, order, next(self._seq), fut))
        self._advance()
        try:
            await fut
        except asyncio.CancelledError:
            self._drop(fut)
            self._advance()
            raise
        finally:
            for e in events:
                with contextlib.suppress(ValueError):
                    e._hooks.remove(woken)
        return any(e.is_set() for e in events)

    def view(self, order: int) -> OrderedClock:
        """This clock as one participant sees it: its wake-ups rank ``order`` among equal times."""
        return OrderedClock(self, order)

    async def participant(self, aw: Awaitable[R]) -> R:
        """Await ``aw`` as a participant that has already :meth:`join` ed; leave after."""
        try:
            return await aw
        finally:
            self.leave()

    async def outside(self, aw: Awaitable[R]) -> R:
        """Await ``aw`` (a thread, the other participants' end) as no participant: time goes on
        meanwhile; join again after."""
        self.leave()
        try:
            return await aw
        finally:
            self.join()

    def _drop(self, fut: asyncio.Future[None]) -> None:
        self._waiting = [w for w in self._waiting if w[3] is not fut]
        heapq.heapify(self._waiting)

    def _advance(self) -> None:
        while self._waiting and len(self._waiting) >= self._active:
            t, _order, _seq, fut = self._waiting[0]
            if t == math.inf:
                return  # every participant waits forever: time stands still
            heapq.heappop(self._waiting)
            if fut.done():  # cancelled meanwhile
                continue
            self._now = max(self._now, t)
            fut.set_result(None)
            return


class OrderedClock:
    """A :class:`LockstepClock` seen by one participant (see :meth:`LockstepClock.view`)."""

    def __init__(self, clock: LockstepClock, order: int) -> None:
        self.clock, self.order = clock, order

    def now(self) -> float:
        return self.clock.now()

    async def sleep_until(self, t: float) -> None:
        await self.clock.sleep_until(t, self.order)

    async def wait(self, events: Sequence[Event], until: float = math.inf) -> bool:
        return await self.clock.wait(events, until, self.order)

    def join(self) -> None:
        self.clock.join()

    def participant(self, aw: Awaitable[R]) -> Coroutine[Any, Any, R]:
        return self.clock.participant(aw)

    def outside(self, aw: Awaitable[R]) -> Awaitable[R]:
        return self.clock.outside(aw)


class _Wake:
    """What a loop driven by a :class:`SteppedClock` yields to it: "resume me at ``t``"."""

    __slots__ = ("t", "order")

    def __init__(self, t: float, order: int) -> None:
        self.t, self.order = t, order

    def __await__(self) -> Generator[_Wake, None, None]:
        yield self  # to SteppedClock.run, which resumes the loop at t


class SteppedClock:
    """Lockstep time for loops it drives itself: :meth:`run` them, they await :meth:`sleep_until`.

    The same order of events as a :class:`LockstepClock`: time stands still while a loop runs
    and jumps to the earliest wake-up (by time, then ``order``, then arrival) once every loop
    waits. A loop may await nothing else (TypeError).
    """

    def __init__(self, start: float = 0.0) -> None:
        self._now = start

    def now(self) -> float:
        return self._now

    async def sleep_until(self, t: float, order: int = 0) -> None:
        await _Wake(t, order)

    def view(self, order: int) -> SteppedView:
        """This clock as one loop sees it: its wake-ups rank ``order`` among equal times."""
        return SteppedView(self, order)

    def run(self, loops: Sequence[Coroutine[Any, Any, Any]]) -> list[Any]:
        """Run ``loops`` to their ends (started in order, as if all waited at ``now()``); return
        their results. The first exception of a loop closes the others and is raised."""
        results: list[Any] = [None] * len(loops)
        waiting: list[tuple[float, int, int, int]] = []  # (t, order, arrival, loop)
        push, pop = heapq.heappush, heapq.heappop
        seq = itertools.count()
        try:
            for i in range(len(loops)):
                push(waiting, (self._now, 0, next(seq), i))
            while waiting:
                t, _order, _seq, i = pop(waiting)
                if t > self._now:
                    self._now = t
                try:
                    wake = loops[i].send(None)
                except StopIteration as stop:
                    results[i] = stop.value
                    continue
                if not isinstance(wake, _Wake):
                    raise TypeError(f"a loop driven by SteppedClock awaited {wake!r}, not the clock")
                push(waiting, (wake.t, wake.order, next(seq), i))
        finally:
            for c in loops:
                c.close()
        return results


class SteppedView:
    """A :class:`SteppedClock` seen by one loop (see :meth:`SteppedClock.view`); its
    ``sleep_until`` is the bare wake-up request, with no coroutine of its own."""

    __slots__ = ("clock", "order")

    def __init__(self, clock: SteppedClock, order: int) -> None:
        self.clock, self.order = clock, order

    def now(self) -> float:
        return self.clock._now

    def sleep_until(self, t: float) -> _Wake:
        return _Wake(t, self.order)
