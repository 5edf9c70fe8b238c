"""Where a campaign's runs execute: sim cases on a pool of local processes (the default:
one case per task, a worker that dies takes only its own case down) or on a Dask
cluster (:mod:`runtime.campaign.cluster`), and ``fleet run`` cases one after the other
on this machine. Every task reports ``{"ok", "error", "wall"}`` and never raises for
its case's own failure."""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import re
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from runtime.campaign.spec import Case
from runtime.errors import FleetError

Job = tuple[Case, dict[str, Any], Path]
"""A case, its mission mapping and its run directory."""
Done = Callable[[Case, dict[str, Any]], None]
"""Called with each case's result as it finishes."""

EXECUTORS = ("local", "dask", "dask-local:N")
_DASK_LOCAL = re.compile(r"^dask-local:(\d+)$")


@dataclass(frozen=True)
class ExecutorSpec:
    """Where sim cases run: ``local`` (a process pool here), ``dask`` (the scheduler at
    ``scheduler``) or ``dask-local:N`` (a Dask cluster of N processes on loopback)."""

    kind: str = "local"
    scheduler: str | None = None
    local_workers: int | None = None
    connect_timeout: float = 30.0

    @property
    def dask(self) -> bool:
        return self.kind == "dask"

    def describe(self) -> str:
        if self.local_workers is not None:
            return f"on a local Dask cluster of {self.local_workers} workers"
        return f"on the Dask scheduler {self.scheduler}" if self.dask else "here"


def parse_executor(text: str | None, scheduler: str | None) -> ExecutorSpec:
    """``--executor`` and ``--scheduler``; FleetError naming the option when they do not fit."""
    text = "local" if text is None else text
    if text == "local":
        if scheduler is not None:
            raise FleetError("--scheduler: only with --executor dask")
        return ExecutorSpec()
    if text == "dask":
        if not scheduler:
            raise FleetError("--scheduler: --executor dask needs the scheduler's address, e.g. tcp://HOST:8786")
        return ExecutorSpec("dask", scheduler=scheduler)
    m = _DASK_LOCAL.match(text)
    if m is not None:
        if scheduler is not None:
            raise FleetError("--scheduler: not with --executor dask-local:N, which starts its own")
        if int(m.group(1)) < 1:
            raise FleetError(f"--executor: dask-local:N needs N >= 1, got {text!r}")
        return ExecutorSpec("dask", local_workers=int(m.group(1)))
    raise FleetError(f"--executor: expected one of {' | '.join(EXECUTORS)}, got {text!r}")


def sim_case(raw: dict[str, Any], source: str, run_dir: str) -> dict[str, Any]:
    """Run one sim case (in a worker process); never raises for the case's own failures."""
    from runtime.app import load_app
    from runtime.sim import simulate

    t0 = time.perf_counter()
    try:
        app = load_app(raw.get("app"))
        mission = app.load_mission(raw, source)
        # No scene: a case is read by the tables, and the scene would triple its file and
        # cost a third of its time (docs/campaigns.md); `fleet sim <case>/mission.yaml` has it.
        simulate(app, mission, Path(run_dir), progress=False, scene=False)
    except Exception as exc:
        Path(run_dir).mkdir(parents=True, exist_ok=True)
        (Path(run_dir) / "error.txt").write_text(traceback.format_exc())
        return {"ok": False, "error": f"{type(exc).__name__}: {exc}", "wall": time.perf_counter() - t0}
    return {"ok": True, "error": "", "wall": time.perf_counter() - t0}


def _result(fut: cf.Future[dict[str, Any]]) -> dict[str, Any]:
    exc = fut.exception()
    if exc is None:
        return fut.result()
    if isinstance(exc, cf.process.BrokenProcessPool):
        return {"ok": False, "wall": 0.0,
                "error": "the worker process died (killed, out of memory or a crash in native code)"}
    return {"ok": False, "wall": 0.0, "error": f"{type(exc).__name__}: {exc}"}


def _mp_context() -> Any:
    # Never fork: the parent may hold threads (rich, Zenoh) and open files.
    return multiprocessing.get_context("spawn")


def run_pool(jobs_in: list[tuple[Case, dict[str, Any], Path]], source: Path, jobs: int,
              done: Callable[[Case, dict[str, Any]], None]) -> None:
    """Run sim cases over a process pool; a worker that dies takes only its own case down."""
    pending = {c.index: (c, raw, d) for c, raw, d in jobs_in}
    workers = max(1, min(jobs, len(pending)))
    ex = cf.ProcessPoolExecutor(max_workers=workers, mp_context=_mp_context())
    try:
        futs = {ex.submit(sim_case, raw, f"{source}#{c.label}", str(d)): c
                for c, raw, d in pending.values()}
        for fut in cf.as_completed(futs):
            if isinstance(fut.exception(), cf.process.BrokenProcessPool):
                break
            c = futs[fut]
            pending.pop(c.index)
            done(c, _result(fut))
        for fut, c in futs.items():  # cases that finished before the pool broke still count
            if (c.index in pending and fut.done() and not fut.cancelled()
                    and not isinstance(fut.exception(), cf.process.BrokenProcessPool)):
                pending.pop(c.index)
                done(c, _result(fut))
    except BaseException:
        ex.shutdown(wait=False, cancel_futures=True)
        raise
    ex.shutdown(wait=True, cancel_futures=True)
    if not pending:
        return
    # A worker died (killed, out of memory, a crash in native code) and broke the pool; it is
    # not known which case it ran, so the rest run one per process to find the culprit.
    def isolated(item: tuple[Case, dict[str, Any], Path]) -> tuple[Case, dict[str, Any]]:
        c, raw, d = item
        with cf.ProcessPoolExecutor(max_workers=1, mp_context=_mp_context()) as one:
            fut = one.submit(sim_case, raw, f"{source}#{c.label}", str(d))
            cf.wait([fut])
            return c, _result(fut)

    items = sorted(pending.values(), key=lambda it: it[0].index)
    with cf.ThreadPoolExecutor(max_workers=workers) as threads:
        for c, res in threads.map(isolated, items):
            done(c, res)


def run_real(item: tuple[Case, dict[str, Any], Path], mission_dir: Path, speed: float) -> dict[str, Any]:
    import yaml

    from runtime.launcher import RunConfig, launch

    case, raw, run_dir = item
    t0 = time.perf_counter()
    mfile = mission_dir / f"{case.label}.yaml"
    mfile.parent.mkdir(parents=True, exist_ok=True)
    mfile.write_text(yaml.safe_dump(raw, sort_keys=False))
    run_dir.mkdir(parents=True, exist_ok=True)
    try:
        with (run_dir / "launcher.log").open("w") as log:
            res = launch(RunConfig(mission=mfile, out=run_dir, speed=speed, progress=False, echo=log))
    except FleetError as exc:
        return {"ok": False, "error": str(exc), "wall": time.perf_counter() - t0}
    if res.exit_code == 130:
        raise KeyboardInterrupt
    if res.exit_code != 0:
        last = next((e for e in reversed(res.events) if e.strip()), "")
        why = last.splitlines()[0] if last else "see launcher.log"
        return {"ok": False, "error": f"fleet run exited with code {res.exit_code}: {why}",
                "wall": time.perf_counter() - t0}
    return {"ok": True, "error": "", "wall": time.perf_counter() - t0}

