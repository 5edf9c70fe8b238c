"""End-to-end message authentication with a fleet key (an HMAC over each message).

Transport security (TLS, access control: docs/security.md) protects links and the
router; the fleet key protects the messages themselves, whatever network carries
them: with a key, every estimate, start and stop message and every reply of the
launcher is the message's bytes followed by HMAC-SHA256(key, bytes) (32 bytes). A
receiver with the key rejects any message whose tag does not verify (reject reason
``auth``), so a process that is not in the fleet cannot steer it even on an open
network. The key comes from a file or the ``FLEET_KEY`` environment variable, never
from the mission.

A tag proves who made the bytes, not when: what binds a message to one run (against
replays) is inside the bytes, under the tag: the run id the launcher draws with
:func:`new_run_id`, tick numbers and send times, and the nonce a query carries
(:func:`new_nonce`) echoed in its reply (docs/protocol.md, section 4a).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
from pathlib import Path

from runtime.errors import FleetError

TAG_BYTES = 32
MIN_KEY_BYTES = 16
ENV_VAR = "FLEET_KEY"
NONCE_BYTES = 16


def new_run_id() -> int:
    """A fresh random run id, 1 <= run < 2**63."""
    return secrets.randbits(63) or 1


def new_nonce() -> bytes:
    """A fresh random query nonce (16 bytes)."""
    return secrets.token_bytes(NONCE_BYTES)


def sign(key: bytes, body: bytes) -> bytes:
    return body + hmac.new(key, body, hashlib.sha256).digest()


def verify(key: bytes, payload: bytes) -> bytes | None:
    """The message's body if its tag verifies, else None."""
    if len(payload) <= TAG_BYTES:
        return None
    body, tag = payload[:-TAG_BYTES], payload[-TAG_BYTES:]
    return body if hmac.compare_digest(hmac.new(key, body, hashlib.sha256).digest(), tag) else None


def seal(key: bytes | None, body: bytes) -> bytes:
    """``body`` signed with ``key``, or unchanged without a key (an unsigned fleet)."""
    return body if key is None else sign(key, body)


def unseal(key: bytes | None, payload: bytes) -> bytes | None:
    """The body of a message sealed with ``key`` (None if its tag does not verify);
    without a key, the payload itself."""
    return payload if key is None else verify(key, payload)


def load_key(path: Path | None = None, *, env: bool = True) -> bytes | None:
    """The fleet key from ``path`` (its bytes, trailing newline stripped) or ``$FLEET_KEY``; None if neither."""
    if path is not None:
        try:
            key = Path(path).read_bytes().rstrip(b"\r\n")
        except OSError as exc:
            raise FleetError(f"--fleet-key-file {path}: {exc.strerror}") from None
        where = str(path)
    elif env and os.environ.get(ENV_VAR):
        key = os.environ[ENV_VAR].encode()
        where = f"${ENV_VAR}"
    else:
        return None
    if len(key) < MIN_KEY_BYTES:
        raise FleetError(f"fleet key from {where}: at least {MIN_KEY_BYTES} bytes needed, got {len(key)}")
    return key
