"""Kept for old scripts: the same as ``fleet certs`` (runtime/certs.py)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from runtime.certs import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
