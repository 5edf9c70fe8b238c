"""A robot's recordings brought back to the launcher over Zenoh at the end of a run.

A robot on another host writes its recording into its own ``--out`` directory. At its end
(after ``robots/robot-<i>[-r].json`` is written and the recording closed) an agent that is
not the launcher's own child serves those files on the queryable
``fleet/<fleet>/rec/<i>``; the launcher fetches each one in chunks, checks its SHA-256,
writes it into its run directory (through a temporary file) and merges, so a multi-host run
ends with a complete run directory, as a local one does. Copying the files by hand and
``fleet merge`` remain the fallback.

Query payload (msgpack): ``{v, nonce, op, name?, offset?}`` with ``op`` one of ``list``
(reply ``files: [{name, size, sha256}]``), ``chunk`` (reply ``name, offset, size, data``:
at most :data:`CHUNK` bytes from ``offset``) and ``done`` (the launcher has everything:
the agent stops serving). Replies are control messages of kind ``recording`` (runtime/
envelope.py) that echo the nonce and name the run, signed with the fleet key when there is
one. The files are read into memory before serving starts, so the queryable only slices
bytes on the transport's thread.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgpack

from runtime import envelope, keys
from runtime.envelope import Reject
from runtime.transport.base import Transport

CHUNK = 256 * 1024
"""Bytes per reply: well under Zenoh's default batch size limits once fragmented."""

SERVE_TIMEOUT_S = 60.0
"""How long an agent serves its recordings when nobody says ``done``."""


def recording_key(fleet: str, robot: int) -> str:
    return keys.recording_key(fleet, robot)


def _files(out_dir: Path, robot: int) -> list[Path]:
    d = out_dir / "robots"
    names = [p for p in sorted(d.glob(f"robot-{robot}.*")) + sorted(d.glob(f"robot-{robot}-*.*"))
             if p.suffix in (".mcap", ".json") and not p.name.startswith(".")]
    return names


class RecordingServer:
    """Serve one robot's recording files until the launcher says ``done`` (or a timeout)."""

    def __init__(self, transport: Transport, fleet: str, robot: int, out_dir: Path, *, key: bytes | None = None,
                 run: int = 0, on_done: Callable[[], None] | None = None) -> None:
        """``on_done()`` is called once :attr:`done` is set (on the transport's thread: it must not block)."""
        self.fleet, self.robot, self.key, self.run = fleet, robot, key, run
        self._on_done = on_done
        self.data = {p.name: p.read_bytes() for p in _files(out_dir, robot)}
        self.digest = {name: hashlib.sha256(b).hexdigest() for name, b in self.data.items()}
        self.done = threading.Event()
        self.served = 0
        self._server = transport.serve(recording_key(fleet, robot), self._on_query)

    def _reply(self, nonce: bytes, fields: dict[str, Any]) -> bytes:
        return envelope.encode_control("recording", self.fleet, self.run, {"nonce": nonce, **fields}, self.key)

    def _on_query(self, payload: bytes | None) -> bytes | None:
        try:
            m = msgpack.unpackb(payload, raw=False) if payload is not None else None
        except Exception:  # a malformed query: nothing to answer
            return None
        if not isinstance(m, dict) or not isinstance(m.get("nonce"), bytes) or len(m["nonce"]) < 16:
            return None
        nonce, op = m["nonce"], m.get("op")
        if op == "list":
            files = [{"name": n, "size": len(b), "sha256": self.digest[n]} for n, b in self.data.items()]
            return self._reply(nonce, {"files": files})
        if op == "chunk" and m.get("name") in self.data and isinstance(m.get("offset"), int):
            b = self.data[m["name"]]
            off = max(0, m["offset"])
            self.served += 1
            return self._reply(nonce, {"name": m["name"], "offset": off, "size": len(b),
                                       "data": b[off:off + CHUNK]})
        if op == "done":
            self.done.set()
            if self._on_done is not None:
                self._on_done()
            return self._reply(nonce, {"ok": True})
        return None

    def close(self) -> None:
        self._server.close()


def _ask(transport: Transport, fleet: str, robot: int, fields: dict[str, Any], key: bytes | None, run: int,
         timeout: float) -> dict[str, Any] | None:
    nonce = secrets.token_bytes(16)
    payload = msgpack.packb({"v": envelope.PROTOCOL_VERSION, "nonce": nonce, **fields}, use_bin_type=True)
    try:
        for reply in transport.query(recording_key(fleet, robot), payload, timeout):
            try:
                m = envelope.decode_control(reply, "recording", fleet, key, run=run)
            except Reject:
                continue
            if m.get("nonce") == nonce:
                return m
    except Exception:
        return None
    return None


def fetch_recordings(transport: Transport, fleet: str, robot: int, run_dir: Path, *, key: bytes | None = None,
                     run: int = 0, timeout: float = 30.0) -> list[str]:
    """Fetch robot ``robot``'s files into ``run_dir/robots``; returns their names ([] if it never
    answered within ``timeout``). Each file is checked against its SHA-256 and renamed into place
    only when complete. Raises nothing."""
    deadline = time.monotonic() + timeout
    listing = None
    while listing is None and time.monotonic() < deadline:
        listing = _ask(transport, fleet, robot, {"op": "list"}, key, run, timeout=min(2.0, deadline - time.monotonic()))
        if listing is None:
            time.sleep(0.2)
    if listing is None:
        return []
    got: list[str] = []
    out = run_dir / "robots"
    out.mkdir(parents=True, exist_ok=True)
    for f in listing.get("files", []):
        name, size, digest = f.get("name"), f.get("size"), f.get("sha256")
        if not isinstance(name, str) or "/" in name or not name.startswith(f"robot-{robot}") or not isinstance(size, int):
            continue
        buf = bytearray()
        while len(buf) < size and time.monotonic() < deadline:
            m = _ask(transport, fleet, robot, {"op": "chunk", "name": name, "offset": len(buf)}, key, run,
                     timeout=min(5.0, max(0.1, deadline - time.monotonic())))
            if m is None or m.get("offset") != len(buf) or not isinstance(m.get("data"), bytes) or not m["data"]:
                continue
            buf.extend(m["data"])
        if len(buf) != size or hashlib.sha256(bytes(buf)).hexdigest() != digest:
            continue
        tmp = out / f".{name}.{os.getpid()}.fetch"
        tmp.write_bytes(bytes(buf))
        os.replace(tmp, out / name)
        got.append(name)
    _ask(transport, fleet, robot, {"op": "done"}, key, run, timeout=2.0)
    return got
