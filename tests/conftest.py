"""Shared fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

from runtime.startup import process_defaults

process_defaults()  # this test process, like a fleet process: one BLAS thread (before numpy)

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"


@pytest.fixture
def configs() -> Path:
    return CONFIGS
