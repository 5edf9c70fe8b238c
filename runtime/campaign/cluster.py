"""Sim cases on a Dask distributed cluster (``fleet campaign --executor dask``).

Each case is one task, :func:`runtime.campaign.executors.sim_case`, submitted with its
mission mapping and its run directory; the task writes the run directory itself and
returns ``{"ok", "error", "wall"}``, exactly as on the local process pool, so the same
seeds give the same results table. The campaign directory must therefore be at the same
path on every worker (a shared file system): this is checked on every worker before
anything is submitted. A worker that dies is Dask's to handle: it reruns the task on
another worker, and gives the case up as failed (``KilledWorker``) after Dask's
``allowed-failures``. The package (``pip install 'fleet-formation[dask]'``) must be
installed on the workers, with the application the missions name.

``dask-local:N`` starts a cluster of N worker processes on loopback for the run (one
thread each, no dashboard) and closes it at the end.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from runtime.campaign.executors import Done, ExecutorSpec, Job, sim_case
from runtime.errors import FleetError


def _distributed() -> Any:
    try:
        import distributed
    except ImportError:
        raise FleetError("--executor: dask needs the dask extra (pip install 'fleet-formation[dask]')") from None
    return distributed


@contextmanager
def client(spec: ExecutorSpec) -> Iterator[Any]:
    """A Dask client for ``spec``: of a new loopback cluster (``dask-local:N``) or of the
    scheduler at ``spec.scheduler``; closed (and the local cluster stopped) on exit."""
    distributed = _distributed()
    if spec.local_workers is not None:
        cluster = distributed.LocalCluster(
            n_workers=spec.local_workers, threads_per_worker=1, processes=True, host="127.0.0.1",
            scheduler_port=0, dashboard_address=None, silence_logs=40)
        try:
            with distributed.Client(cluster, set_as_default=False) as c:
                yield c
        finally:
            cluster.close()
        return
    try:
        c = distributed.Client(spec.scheduler, timeout=spec.connect_timeout, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise FleetError(f"--scheduler: cannot reach the Dask scheduler at {spec.scheduler}: {exc}") from None
    try:
        yield c
    finally:
        c.close()


def _sees(path: str) -> bool:
    return os.path.isdir(path) and os.access(path, os.W_OK)


def check_shared(c: Any, out_dir: Path) -> None:
    """Every worker must see the campaign directory (writable) at the same path."""
    seen = c.run(_sees, str(out_dir.resolve()))
    if not seen:
        raise FleetError("--scheduler: the Dask cluster has no worker")
    blind = sorted(w for w, ok in seen.items() if not ok)
    if blind:
        raise FleetError(f"--out: worker {blind[0]} cannot write {out_dir.resolve()}: the campaign "
                         f"directory must be on a file system every worker shares, at the same path")


def run_dask(jobs: list[Job], source: Path, spec: ExecutorSpec, done: Done, out_dir: Path) -> None:
    """Run sim cases on a Dask cluster, one task per case; report each as it finishes."""
    distributed = _distributed()
    with client(spec) as c:
        check_shared(c, out_dir)
        futs = {}
        for case, raw, run_dir in jobs:
            fut = c.submit(sim_case, raw, f"{source}#{case.label}", str(run_dir.resolve()),
                           key=f"fleet-case-{case.index}-{case.label}", pure=False, retries=0)
            futs[fut] = case
        try:
            for fut in distributed.as_completed(list(futs), loop=c.loop):
                case = futs[fut]
                try:
                    res = fut.result()
                except Exception as exc:  # KilledWorker, a worker without the package, ...
                    res = {"ok": False, "wall": 0.0, "error": f"on the Dask cluster: {type(exc).__name__}: {exc}"}
                done(case, res)
        except BaseException:
            c.cancel(list(futs), force=True)
            raise
