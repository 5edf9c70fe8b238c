"""The robot loop's clocks (runtime/clock.py)."""

from __future__ import annotations

import asyncio
import math
import threading

import pytest

from runtime.clock import Event, LockstepClock, SteppedClock, WallClock, threadsafe_set


def test_lockstep_wakes_by_time_then_order_and_only_once_everyone_waits():
    clock = LockstepClock(start=10.0)
    woke: list[tuple[str, float]] = []

    async def sleeper(name: str, order: int, times: list[float]) -> None:
        view = clock.view(order)
        for t in times:
            await view.sleep_until(t)
            woke.append((name, clock.now()))

    async def main() -> None:
        for _ in range(3):
            clock.join()
        await asyncio.gather(clock.participant(sleeper("b", 1, [11.0, 12.0])),
                             clock.participant(sleeper("a", 0, [12.0, 13.0])),
                             clock.participant(sleeper("c", 2, [9.0, 12.0])))

    asyncio.run(asyncio.wait_for(main(), 10))
    # A time already past wakes at once, without turning the clock back; ties go by order.
    assert woke == [("c", 10.0), ("b", 11.0), ("a", 12.0), ("b", 12.0), ("c", 12.0), ("a", 13.0)]


def test_lockstep_goes_on_when_a_sleeper_is_cancelled():
    clock = LockstepClock()

    async def main() -> float:
        clock.join()
        clock.join()
        doomed = asyncio.ensure_future(clock.participant(clock.sleep_until(5.0)))
        await asyncio.sleep(0)  # let it wait
        doomed.cancel()
        with pytest.raises(asyncio.CancelledError):
            await doomed
        await clock.participant(clock.sleep_until(7.0))
        return clock.now()

    assert asyncio.run(asyncio.wait_for(main(), 10)) == 7.0


def _stepped_run(sleeps: dict[str, tuple[int, list[float]]]) -> list[tuple[str, float]]:
    clock = SteppedClock(start=10.0)
    woke: list[tuple[str, float]] = []

    async def sleeper(name: str, order: int, times: list[float]) -> str:
        view = clock.view(order)
        for t in times:
            await view.sleep_until(t)
            woke.append((name, clock.now()))
        return name

    assert clock.run([sleeper(n, o, ts) for n, (o, ts) in sleeps.items()]) == list(sleeps)
    return woke


def test_the_stepped_clock_wakes_in_the_lockstep_clocks_order():
    sleeps = {"b": (1, [11.0, 12.0]), "a": (0, [12.0, 13.0]), "c": (2, [9.0, 12.0])}
    assert _stepped_run(sleeps) == [("c", 10.0), ("b", 11.0), ("a", 12.0), ("b", 12.0), ("c", 12.0), ("a", 13.0)]
    # Same times, orders and arrivals as the event-loop clock: the same sequence.
    clock = LockstepClock(start=10.0)
    woke: list[tuple[str, float]] = []

    async def sleeper(name: str, order: int, times: list[float]) -> None:
        for t in times:
            await clock.view(order).sleep_until(t)
            woke.append((name, clock.now()))

    async def main() -> None:
        for _ in sleeps:
            clock.join()
        await asyncio.gather(*(clock.participant(sleeper(n, o, ts)) for n, (o, ts) in sleeps.items()))

    asyncio.run(asyncio.wait_for(main(), 10))
    assert woke == _stepped_run(sleeps)


def test_the_stepped_clock_refuses_a_loop_that_awaits_anything_else_and_closes_the_rest():
    clock = SteppedClock()
    closed: list[str] = []

    async def other() -> None:
        try:
            await clock.sleep_until(5.0)
        finally:
            closed.append("other")

    async def bad() -> None:
        await asyncio.sleep(0)

    with pytest.raises(TypeError, match="not the clock"):
        clock.run([other(), bad()])
    assert closed == ["other"]  # the loop left waiting was closed, not leaked


def test_the_wall_clock_reads_unix_time_and_waits_until_a_time():
    import time

    async def main() -> tuple[float, float, float]:
        clock = WallClock(offset_s=2.0)
        before = clock.now()
        await clock.sleep_until(before + 0.01)
        return time.time(), before, clock.now()

    unix, before, after = asyncio.run(main())
    assert abs(before - 2.0 - unix) < 1.0  # unix time, shifted by the offset
    assert after >= before + 0.01


def test_lockstep_wait_wakes_on_a_set_event_at_the_same_time_or_at_its_deadline():
    """A participant waiting on an event is waiting: time moves on without it, and the event set by
    another participant wakes it before time moves on again; with no event, its deadline wakes it."""
    clock = LockstepClock(start=0.0)
    ev, never = Event(), Event()
    seen: list[tuple[str, float, bool]] = []

    async def waiter() -> None:
        for name, events, until in (("event", [ev, never], 100.0), ("deadline", [never], 7.0),
                                    ("forever", [ev], math.inf)):  # ev is set already: at once
            got = await clock.wait(events, until)
            seen.append((name, clock.now(), got))

    async def setter() -> None:
        await clock.sleep_until(3.0)
        ev.set()
        await clock.sleep_until(3.0)  # a sleep that would let time move on if the waiter did not run
        seen.append(("setter", clock.now(), True))

    async def main() -> None:
        clock.join()
        clock.join()
        await asyncio.gather(clock.participant(waiter()), clock.participant(setter()))

    asyncio.run(asyncio.wait_for(main(), 10))
    assert seen == [("event", 3.0, True), ("setter", 3.0, True), ("deadline", 7.0, False), ("forever", 7.0, True)]


def test_lockstep_wait_refuses_a_plain_asyncio_event():
    clock = LockstepClock()

    async def main() -> None:
        await clock.wait([asyncio.Event()], until=1.0)

    with pytest.raises(TypeError, match="runtime.clock.Event"):
        asyncio.run(main())


def test_an_event_set_from_another_thread_wakes_a_wall_clock_wait():
    async def main() -> tuple[bool, bool]:
        loop = asyncio.get_running_loop()
        clock = WallClock()
        ev = Event()
        wake = threadsafe_set(ev, loop)
        threading.Thread(target=wake).start()
        got = await clock.wait([ev], until=clock.now() + 30.0)
        timed_out = await clock.wait([Event()], until=clock.now() + 0.01)
        return got, timed_out

    assert asyncio.run(main()) == (True, False)


def test_outside_lets_time_go_on_while_a_participant_waits_on_something_else():
    clock = LockstepClock()
    order: list[tuple[str, float]] = []

    async def ticker() -> None:
        for t in (1.0, 2.0, 3.0):
            await clock.sleep_until(t)
        order.append(("ticker done", clock.now()))

    async def main() -> None:
        clock.join()
        tick = asyncio.ensure_future(clock.participant(ticker()))
        clock.join()

        async def me() -> None:
            await clock.outside(tick)  # would deadlock if the clock waited for this participant
            order.append(("me", clock.now()))

        await clock.participant(me())

    asyncio.run(asyncio.wait_for(main(), 10))
    assert order == [("ticker done", 3.0), ("me", 3.0)]
