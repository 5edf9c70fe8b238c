from runtime.launcher import id_ranges


def test_id_ranges_read_like_a_person_would_write_them() -> None:
    assert id_ranges([0, 1, 2, 5, 7, 8, 9, 199]) == "0-2, 5, 7-9, 199"
    assert id_ranges([3]) == "3"
    assert id_ranges([4, 2, 3]) == "2-4"
    assert id_ranges(list(range(200))) == "0-199"
    assert id_ranges([]) == ""


def _launcher(tmp_path, **kw):  # noqa: ANN001, ANN202
    from runtime.launcher import Launcher, RunConfig
    from tests.conftest import CONFIGS

    return Launcher(RunConfig(mission=CONFIGS / "quick.yaml", out=tmp_path / "run", progress=False, **kw))


def test_waiting_for_the_robots_wakes_on_liveliness_not_on_a_timer(tmp_path) -> None:  # noqa: ANN001
    """The launcher's wait for every robot looks at the alive set once per change it is told of:
    the number of looks is set by the events, however long they take to come."""
    import asyncio

    from runtime.transport.memory import MemoryBus

    launcher = _launcher(tmp_path)
    bus = MemoryBus()
    robots = bus.peer()
    watch = bus.watch_alive("fleet/f/alive", int)
    looks = [0]
    real_alive = watch.alive

    def alive() -> frozenset[int]:
        looks[0] += 1
        return real_alive()

    watch.alive = alive  # type: ignore[method-assign]
    launcher.watcher = watch

    async def main() -> bool:
        loop = asyncio.get_running_loop()
        watch.on_change(lambda: loop.call_soon_threadsafe(launcher._alive_changed.set))
        for k, i in enumerate((0, 1, 2)):  # three robots, well apart
            loop.call_later(0.3 * (k + 1), robots.declare_alive, f"fleet/f/alive/{i}")
        return await launcher._wait_alive({0, 1, 2}, 30.0, "udp/127.0.0.1:1")

    assert asyncio.run(main())
    # Before any robot, then at most once per robot (two that come together are seen together);
    # a wait that polled would look about ten times a second.
    assert 2 <= looks[0] <= 4
    bus.close()
    robots.close()


def test_the_launcher_closes_everything_it_opened_when_its_run_fails(tmp_path) -> None:  # noqa: ANN001
    """``async with Launcher``: a failure inside still stops the hub process, closes the transport
    (its liveliness token and watch)."""
    import asyncio
    import os
    import signal

    import pytest

    from runtime import rundir

    launcher = _launcher(tmp_path)

    async def main() -> None:
        async with launcher:
            assert launcher.hubproc.alive()
            assert launcher.hub.connected()
            raise RuntimeError("the run failed")

    try:
        with pytest.raises(RuntimeError, match="the run failed"):
            asyncio.run(main())
        assert not launcher.hubproc.alive()
        assert not launcher.hub.connected()
        assert launcher.hub.query("hub/ping", None, 0.2) == []
    finally:
        pid = launcher.hubproc.pid if launcher.hubproc is not None else None
        if pid is not None and launcher.hubproc.alive():
            os.kill(pid, signal.SIGKILL)
        rundir.release_run_dir(launcher.run_dir)


def test_a_token_gone_mid_run_is_news_and_one_gone_after_the_last_tick_is_not(tmp_path) -> None:  # noqa: ANN001
    """The launcher judges liveliness on each change (after its next look at the hub): a robot gone
    mid-run is lost; one that leaves once its last tick is due (the last multiple of T, before the
    duration when T does not divide it) is not."""
    import asyncio
    import math

    from runtime.transport.memory import MemoryBus

    launcher = _launcher(tmp_path)
    T = launcher.mission.sample_time
    bus = MemoryBus()
    robots = bus.peer()
    tokens = {i: robots.declare_alive(f"fleet/f/alive/{i}") for i in (0, 1, 2)}
    launcher.watcher = bus.watch_alive("fleet/f/alive", int)
    launcher._faults = None
    m = launcher.mission
    launcher._t_last = math.floor(m.duration / T + 1e-9) * T  # as the launcher computes it
    launcher._period = T
    clock = [10 * T]
    launcher._t_now = lambda: clock[0]  # type: ignore[method-assign]
    said: asyncio.Queue[str] = asyncio.Queue()
    real_say = launcher.say

    def say(text: str) -> None:
        real_say(text)
        said.put_nowait(text)

    launcher.say = say  # type: ignore[method-assign]

    async def supervision() -> None:  # the real one looks at the hub ten times a second
        while True:
            launcher._beat.set()
            await asyncio.sleep(0.01)

    async def main() -> None:
        loop = asyncio.get_running_loop()
        launcher.watcher.on_change(lambda: loop.call_soon_threadsafe(launcher._alive_changed.set))
        launcher._last_beat = launcher.clock.now()  # the loops' clock (the wall clock here)
        tasks = [asyncio.create_task(launcher._liveliness_loop()), asyncio.create_task(supervision())]
        await asyncio.sleep(0)  # one step of each task: the loop has seen every robot alive
        try:
            tokens[1].close()
            assert "robot 1 is gone" in await asyncio.wait_for(said.get(), 10.0)
            clock[0] = launcher._t_last - 0.1 * T  # its last tick is due (a timer may fire a little early)
            tokens[2].close()
            tokens[1] = robots.declare_alive("fleet/f/alive/1")
            assert "robot 1 is back" in await asyncio.wait_for(said.get(), 10.0)
        finally:
            for t in tasks:
                t.cancel()

    asyncio.run(main())
    assert not any("robot 2" in e for e in launcher.events)
    assert launcher.lost_robots == {}
    bus.close()
    robots.close()
