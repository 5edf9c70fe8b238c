"""What the benchmarks that compare this tree with another revision share: the other revision
checked out in a temporary worktree (removed afterwards), this tree's short hash, and the
load average to print beside the figures."""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def checkout(rev: str) -> Iterator[Path]:
    """``rev`` of this repository in a temporary worktree, removed when the block ends."""
    tmp = Path(tempfile.mkdtemp(prefix="bench-old-"))
    tree = tmp / "tree"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), rev],
                   check=True, capture_output=True)
    try:
        yield tree
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)],
                       check=False, capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)


def head() -> str:
    """This tree's short commit hash."""
    return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True).stdout.strip()


def load_average() -> str:
    return " ".join(f"{v:.1f}" for v in os.getloadavg())
