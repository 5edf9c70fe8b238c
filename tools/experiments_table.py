"""Kept for old scripts: the table of docs/experiments.md is now ``fleet table``.

    fleet table RUN_DIR...             # steady-state errors, one row per run
    fleet table --moving RUN_DIR...    # while the centroid travels (from 30 s)

This file forwards its arguments to it.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from runtime.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(["table", *sys.argv[1:]]))
