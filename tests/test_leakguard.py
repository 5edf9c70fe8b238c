"""The leak guard (tests/leakguard.py) sees what a test leaves behind, and nothing else."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import threading

import pytest

from tests import leakguard
from tests.runtime.fleetproc import pid_alive, wait_until


def test_a_clean_block_leaks_nothing() -> None:
    before = leakguard.snapshot()
    th = threading.Thread(target=lambda: None)
    th.start()
    subprocess.run([sys.executable, "-c", "pass"], check=True, timeout=60)
    asyncio.run(asyncio.sleep(0))
    assert leakguard.leaks(before, grace=5.0) == []


def test_a_running_thread_is_a_leak() -> None:
    stop = threading.Event()
    before = leakguard.snapshot()
    th = threading.Thread(target=stop.wait, name="left-running", daemon=True)
    th.start()
    try:
        problems = leakguard.leaks(before, grace=0.05)
    finally:
        stop.set()
        th.join(timeout=10)
    assert problems == ["thread 'left-running' (daemon=True) is still running"]


def test_a_child_process_and_an_orphaned_grandchild_are_leaks() -> None:
    if not leakguard.become_subreaper():
        pytest.skip("this system cannot make the test process a child subreaper")
    before = leakguard.snapshot()
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    # A shell that starts a grandchild and exits: the grandchild is reparented to us.
    out = subprocess.run(["sh", "-c", "sleep 600 >/dev/null 2>&1 & echo $!"], capture_output=True,
                         text=True, check=True, timeout=60).stdout
    orphan = int(out.split()[0])
    try:
        wait_until(lambda: orphan in leakguard.children(), 10.0, "the orphan to be reparented")
        problems = leakguard.leaks(before, grace=0.05)
    finally:
        child.kill()
        child.wait(timeout=10)
        os.kill(orphan, signal.SIGKILL)
        wait_until(lambda: not pid_alive(orphan), 10.0, "the orphan to die")
    assert any(f"child process {child.pid} " in p for p in problems), problems
    assert any(f"child process {orphan} " in p and "sleep 600" in p for p in problems), problems
    assert leakguard.leaks(before, grace=5.0) == []  # both gone: the zombie is reaped


def test_a_task_left_to_the_runner_is_a_leak() -> None:
    async def forgotten() -> None:
        await asyncio.Event().wait()

    async def main() -> None:
        asyncio.get_running_loop().create_task(forgotten(), name="forgotten-task")
        await asyncio.sleep(0)

    before = leakguard.snapshot()
    asyncio.run(main())
    problems = leakguard.leaks(before, grace=0.05)
    assert len(problems) == 1, problems
    assert "forgotten-task" in problems[0]
