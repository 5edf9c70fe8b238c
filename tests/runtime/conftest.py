"""Fixtures shared by the runtime tests."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from runtime.transport.zenoh import Hub


@pytest.fixture(scope="module")
def hub() -> Iterator[Hub]:
    """A Zenoh router on a free loopback UDP port, for one test module."""
    h = Hub(["udp/127.0.0.1:0"])
    try:
        h.wait_ready(5.0)
        yield h
    finally:
        h.close()
