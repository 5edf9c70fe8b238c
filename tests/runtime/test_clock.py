"""The robot loop's clocks (runtime/clock.py)."""

from __future__ import annotations

import asyncio

import pytest

from runtime.clock import LockstepClock, SteppedClock, WallClock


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
