"""Robot processes import only the installed package, whatever the working directory.

A user who stands in a directory holding a ``runtime/`` package of their own and a
``robots.py`` must still get this project's code in every process of a run: the
launcher, the hub and each robot agent. The foreign modules write a marker file when
imported, so a test sees an import even where the process then goes on.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pytest

from runtime.startup import SINGLE_THREAD_VARS
from tests.conftest import CONFIGS
from tests.runtime.fleetproc import fleet_process

MARKER = "FOREIGN_CODE_IMPORTED"


def fleet_command() -> list[str]:
    """The installed ``fleet`` console script, as a user runs it."""
    script = Path(sys.executable).parent / "fleet"
    found = str(script) if script.is_file() else shutil.which("fleet")
    if found is None:
        pytest.skip("the fleet console script is not installed next to this Python")
    return [found]


def foreign_directory(tmp_path: Path) -> Path:
    """A working directory with a foreign ``runtime`` package and ``robots`` module."""
    cwd = tmp_path / "user"
    (cwd / "runtime").mkdir(parents=True)
    plant = (f"import pathlib\n"
             f"pathlib.Path({str(cwd)!r}, {MARKER!r}).open('a').write(__name__ + '\\n')\n"
             f"raise ImportError('foreign ' + __name__ + ' imported')\n")
    (cwd / "runtime" / "__init__.py").write_text(plant)
    (cwd / "robots.py").write_text(plant)
    (cwd / "mission.yaml").write_text((CONFIGS / "quick.yaml").read_text())
    return cwd


@pytest.mark.processes
def test_fleet_run_from_a_directory_with_a_foreign_runtime_package(tmp_path: Path) -> None:
    cwd = foreign_directory(tmp_path)
    out = tmp_path / "run"
    with fleet_process(["run", "mission.yaml", "--speed", "10", "--out", str(out), "--no-progress"],
                       cwd=cwd, command=fleet_command()) as p:
        code = p.wait(timeout=180)
    assert not (cwd / MARKER).exists(), (cwd / MARKER).read_text()
    assert code == 0, "".join(p.err)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["fleet"]["robots_recorded"] == 4
    assert [ln for ln in p.out if ln.strip()][-1].startswith("fleet run: ok:"), "".join(p.out)


@pytest.mark.processes
def test_fleet_sim_from_a_directory_with_a_foreign_runtime_package(tmp_path: Path) -> None:
    cwd = foreign_directory(tmp_path)
    out = tmp_path / "sim"
    with fleet_process(["sim", "mission.yaml", "--out", str(out), "--no-progress"],
                       cwd=cwd, command=fleet_command()) as p:
        code = p.wait(timeout=120)
    assert not (cwd / MARKER).exists(), (cwd / MARKER).read_text()
    assert code == 0, "".join(p.err)
    assert (out / "summary.json").is_file()


def test_importing_the_package_changes_no_environment_variable() -> None:
    """``import runtime`` (and its command line module) leaves os.environ alone; the ``fleet``
    entry point sets one BLAS thread for its process, unless the environment says otherwise."""
    import subprocess

    env_vars = list(SINGLE_THREAD_VARS)
    code = ("import os, json; before = dict(os.environ); import runtime, runtime.cli; "
            "print(json.dumps([k for k in set(before) | set(os.environ) if before.get(k) != os.environ.get(k)]))")
    env = {k: v for k, v in __import__("os").environ.items() if k not in env_vars}
    proc = subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True, timeout=60,
                          env=env, check=True)
    assert json.loads(proc.stdout) == []
    code = ("import os, runtime.__main__ as m, runtime.startup as s; s.process_defaults(); "
            "print(os.environ['OPENBLAS_NUM_THREADS'], os.environ['OMP_NUM_THREADS'])")
    proc = subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True, timeout=60,
                          env={**env, "OMP_NUM_THREADS": "2"}, check=True)
    assert proc.stdout.split() == ["1", "2"]
