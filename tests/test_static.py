"""The static checks CI runs with the tests: ruff over the repository, mypy over the package.

Both are configured in pyproject.toml ([tool.ruff], [tool.mypy]) and installed by the
``test`` extra. A finding fails the test with the checker's own report.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from tests.conftest import ROOT


def _run(argv: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", *argv], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)


def test_ruff_finds_nothing() -> None:
    proc = _run(["ruff", "check", "--no-cache", "."])
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_mypy_finds_nothing(tmp_path: Path) -> None:
    """``mypy`` with the files of [tool.mypy] (runtime and robots)."""
    proc = _run(["mypy", "--cache-dir", str(tmp_path / "mypy"), "--no-error-summary"])
    assert proc.returncode == 0, proc.stdout + proc.stderr
