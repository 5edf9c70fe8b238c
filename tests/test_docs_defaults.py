"""Defaults the docs state are the code's own (a changed default fails here until the docs follow)."""

from __future__ import annotations

from runtime import agent, launcher, zenohcfg
from runtime.hubproc import HUB_LEASE_MS
from tests.conftest import ROOT

DOCS = ROOT / "docs"


def _text(name: str) -> str:
    return " ".join((DOCS / name).read_text().split())


def test_alive_timeout_default_is_documented() -> None:
    assert (f"`--alive-timeout`, default {launcher.ALIVE_TIMEOUT_S:g} s + "
            f"{launcher.ALIVE_TIMEOUT_PER_ROBOT_S:g} s per local robot") in _text("deploy.md")


def test_transport_settings_table_is_the_code() -> None:
    text = _text("protocol.md")
    assert (f"| `connect/timeout_ms` | bounded: {agent.CONNECT_TIMEOUT_MS} for an agent, "
            f"{zenohcfg.DEFAULT_CONNECT_TIMEOUT_MS} for other clients |") in text
    assert f"| `transport/link/tx/lease` | {HUB_LEASE_MS} ms for the hub" in text
    assert launcher.RunConfig(mission=ROOT).lease_ms == HUB_LEASE_MS
    assert f"| `transport/unicast/open_timeout` | {zenohcfg.OPEN_TIMEOUT_MS} ms for clients |" in text
    for c in (zenohcfg.client_config(["tcp/127.0.0.1:7447"]), zenohcfg.router_config(["tcp/127.0.0.1:0"])):
        assert c.get_json("transport/shared_memory/enabled") == "false"
    assert "| `transport/shared_memory/enabled` | `false` (agents, launcher, hub, `fleet router` without `--zenoh-config`) |" in text


def test_launcher_timeout_default_is_documented() -> None:
    text = _text("protocol.md") + _text("deploy.md") + _text("reliability.md")
    assert f"`--launcher-timeout` ({agent.LAUNCHER_TIMEOUT_S:g} s by default" in text


def test_the_example_robot_files_reconnect_like_an_agents_own_session() -> None:
    """configs/hosts/robot*.json5 bound one handshake as ``fleet agent --connect`` does: with
    Zenoh's 10 s default a robot whose cable came back waited up to 10 s over UDP (4.97-7.04 s
    measured with tools/rejoin.py, against 0.45-1.91 s with 2 s: docs/deploy.md)."""
    import json

    import zenoh

    for name in ("robot.json5", "robot-mtls.json5"):
        cfg = zenoh.Config.from_file(str(ROOT / "configs" / "hosts" / name))
        assert json.loads(cfg.get_json("transport/unicast/open_timeout")) == zenohcfg.OPEN_TIMEOUT_MS, name
        assert json.loads(cfg.get_json("connect/retry")) == zenohcfg._RETRY, name
