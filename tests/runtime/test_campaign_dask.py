"""``fleet campaign --executor dask``: the cases on a Dask cluster give the same table.

The cluster is a ``distributed.LocalCluster`` of two worker processes on loopback (no
dashboard), started by the test and closed by it; the campaign reaches it by its
scheduler address, as it would a cluster on other hosts.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import pytest

from runtime import campaign, cli
from tests.runtime.test_campaign import write_campaign

distributed = pytest.importorskip("distributed", reason="the dask extra is not installed "
                                                        "(pip install '.[dask]'; the test extra has it)")

GRID = {"grid": {"network.loss": [0.0, 0.3], "seed": [1, 2]}, "name": "dask-equal"}


def rows(path: Path) -> list[dict[str, str]]:
    """results.csv without the wall time, the only column that may differ."""
    with path.open(newline="") as f:
        return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in csv.DictReader(f)]


@pytest.fixture
def cluster() -> Any:
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  scheduler_port=0, dashboard_address=None, silence_logs=40) as c:
        yield c


@pytest.mark.processes
def test_a_dask_cluster_gives_the_local_executors_table(tmp_path: Path, cluster: Any,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    path = write_campaign(tmp_path, GRID)
    local = campaign.run_campaign(campaign.CampaignConfig(path, out=tmp_path / "local", jobs=2, progress=False))
    assert local.exit_code == 0, [o.error for o in local.failed]
    code = cli.main(["campaign", str(path), "--out", str(tmp_path / "dask"), "--no-progress",
                     "--executor", "dask", "--scheduler", cluster.scheduler_address])
    assert code == 0, capsys.readouterr().err
    want = rows(tmp_path / "local" / "dask-equal" / "results.csv")
    got = rows(tmp_path / "dask" / "dask-equal" / "results.csv")
    assert len(want) == 4
    assert all(r["status"] == "ok" for r in want)
    assert float(want[-1]["net.measured_loss"]) > 0.1  # the table holds real, differing runs
    assert got == want
    # Each case ran on a worker of the cluster, into the campaign's own directory.
    assert len(list((tmp_path / "dask" / "dask-equal").glob("*/summary.json"))) == 4


@pytest.mark.processes
def test_dask_local_starts_and_stops_its_own_cluster(tmp_path: Path) -> None:
    path = write_campaign(tmp_path, {"grid": {"seed": [1, 2]}, "name": "dask-own"})
    res = campaign.run_campaign(campaign.CampaignConfig(path, out=tmp_path / "out", progress=False,
                                                        executor="dask-local:2"))
    assert res.exit_code == 0, [o.error for o in res.failed]
    assert [r["status"] for r in res.rows] == ["ok", "ok"]
    local = campaign.run_campaign(campaign.CampaignConfig(path, out=tmp_path / "local", progress=False, jobs=1))
    assert rows(res.files[0]) == rows(local.files[0])


@pytest.mark.parametrize(("argv", "message"), [
    (["--executor", "dask"], "--scheduler: --executor dask needs the scheduler's address"),
    (["--executor", "dask-local:0"], "--executor: dask-local:N needs N >= 1"),
    (["--executor", "spark"], "--executor: expected one of local | dask | dask-local:N, got 'spark'"),
    (["--scheduler", "tcp://127.0.0.1:1"], "--scheduler: only with --executor dask"),
    (["--executor", "dask-local:2", "--mode", "run"], "--executor: mode run runs its cases here"),
])
def test_bad_executor_options_exit_2_naming_the_option(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                       argv: list[str], message: str) -> None:
    path = write_campaign(tmp_path, {"grid": {"seed": [1]}})
    assert cli.main(["campaign", str(path), "--out", str(tmp_path / "o"), "--no-progress", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert message in err[0]
