"""The msgpack envelope every robot publishes each tick, and the framing of the launcher's
control messages (both specified in docs/protocol.md).

An envelope is a msgpack map with these keys (all required)::

    v      int     protocol version (PROTOCOL_VERSION)
    fleet  str     fleet id; messages of another fleet are rejected
    run    int     run id: drawn by the launcher for one run; messages of another run are replays
    src    int     sender robot id, 0 <= src < N
    inc    int     incarnation: a random 63-bit id drawn when the sender's process starts
    seq    int     sequence number, +1 per message within an incarnation
    k      int     the tick the payload refers to (an estimate published at the end of tick k
                   refers to tick k+1); receivers select estimates by k, never by t
    t      float   mission time [s] of tick k as the sender computed it (k T; informational)
    sent   float   mission time [s] at which the sender published it (its tick time)
    shape  [int]   payload shape, e.g. [N, n]
    data   bin     payload, little-endian IEEE-754 float64, C order, prod(shape)*8 bytes

With a fleet key the map is followed by its HMAC-SHA256 tag (runtime/auth.py), so the run
id and the tick are covered by the tag. Decoding validates everything before the payload can
reach a robot's step; failures raise :class:`Reject` with a reason from
:data:`REJECT_REASONS`. What depends on the receiver's state (its run, its tick, what it
already accepted) is checked by :class:`runtime.inbox.Inbox`.

Control messages (start, stop, the launcher's replies) are msgpack maps with ``v``,
``kind``, ``fleet`` and ``run``, sealed the same way: :func:`encode_control`,
:func:`decode_control`, and :func:`window_reject` for their send time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from runtime import auth

PROTOCOL_VERSION = 2

REJECT_REASONS = ("auth", "malformed", "version", "fleet", "sender", "shape", "nonfinite", "replay",
                  "future", "stale")

CONTROL_WINDOW_S = 10.0
"""A start or stop is accepted only if its send time is within this many seconds of the
receiver's clock (read as the launcher's when the clock offset was measured)."""

_F64LE = np.dtype("<f8")


class Reject(Exception):
    """A received message that must not reach the robot; ``reason`` is one of REJECT_REASONS."""

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}" if detail else reason)


@dataclass(frozen=True, slots=True)
class Envelope:
    fleet: str
    src: int
    inc: int
    seq: int
    t: float
    data: np.ndarray  # shape as sent, float64
    sent: float = 0.0
    k: int = 0
    """The tick the payload refers to."""
    run: int = 0


def encode(fleet: str, src: int, inc: int, seq: int, t: float, data: np.ndarray,
           sent: float | None = None, key: bytes | None = None, *, tick: int = 0, run: int = 0) -> bytes:
    """Pack one envelope for tick ``tick`` of run ``run``; ``sent`` defaults to ``t``; with a fleet
    ``key`` the HMAC tag is appended. A receiver accepts from one sender only increasing ticks."""
    arr = np.ascontiguousarray(data, dtype=_F64LE)
    body = msgpack.packb(
        {"v": PROTOCOL_VERSION, "fleet": fleet, "run": int(run), "src": int(src), "inc": int(inc),
         "seq": int(seq), "k": int(tick), "t": float(t), "sent": float(t if sent is None else sent),
         "shape": list(arr.shape), "data": arr.tobytes()},
        use_bin_type=True,
    )
    return auth.seal(key, body)


def _int(m: dict[str, Any], key: str) -> int:
    v = m.get(key)
    if isinstance(v, bool) or not isinstance(v, int):
        raise Reject("malformed", f"{key} is not an integer")
    return v


class Opened(bytes):
    """A received payload (it is those bytes) unpacked once: its msgpack map and where the map ends.

    The wire layout is the map, then (with a fleet key) its HMAC tag of
    :data:`runtime.auth.TAG_BYTES`. A layer that needs a field before the receiver's
    validation (the fault injector needs ``sent``) opens the payload with :func:`open_payload`
    and passes the :class:`Opened` on; :func:`decode` then checks the tag over the same bytes
    and validates the map it already has, instead of unpacking again.
    """

    map: dict[str, Any] | None
    """The map at the start of the payload; None if the payload does not start with one."""
    end: int
    """Where the map ends (the tag, if any, follows)."""
    error: str

    @property
    def sent(self) -> float | None:
        """The envelope's ``sent`` [s], or None when there is no map with a finite numeric one."""
        sent = self.map.get("sent") if self.map is not None else None
        if isinstance(sent, bool) or not isinstance(sent, int | float) or not math.isfinite(sent):
            return None
        return float(sent)


def open_payload(payload: bytes) -> Opened:
    """``payload`` unpacked once (no validation, no tag check): see :class:`Opened`."""
    if isinstance(payload, Opened):
        return payload
    out = Opened(payload)
    out.map, out.end, out.error = None, len(payload), ""
    try:
        m = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except msgpack.ExtraData as extra:  # a map followed by something: the HMAC tag, if sealed
        m = extra.unpacked
        out.end = len(payload) - len(extra.extra)
        out.error = "ExtraData"
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        out.error = type(exc).__name__
        return out
    if isinstance(m, dict):
        out.map = m
    elif not out.error:
        out.error = "not a map"
    return out


def _body(payload: bytes, key: bytes | None) -> dict[str, Any]:
    """The msgpack map of a payload, its HMAC tag checked first with a fleet ``key``.

    An :class:`Opened` payload is not unpacked again: with a key, the tag is checked over the
    bytes before its map's end; without one, the map must be the whole payload."""
    if isinstance(payload, Opened):
        if key is not None:
            if auth.verify(key, payload) is None:
                raise Reject("auth", "missing or invalid HMAC tag")
            if payload.map is not None and payload.end == len(payload) - auth.TAG_BYTES:
                return payload.map
            payload = bytes(payload)  # the tag verified over bytes that are not exactly one map: unpack them
        elif payload.map is not None and payload.end == len(payload):
            return payload.map
        else:
            raise Reject("malformed", payload.error or "not a map")
    if key is not None:
        body = auth.verify(key, payload)
        if body is None:
            raise Reject("auth", "missing or invalid HMAC tag")
        payload = body
    try:
        m = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise Reject("malformed", type(exc).__name__) from None
    if not isinstance(m, dict):
        raise Reject("malformed", "not a map")
    return m


def _version_and_fleet(m: dict[str, Any], fleet: str) -> None:
    if type(m.get("v")) is not int or m.get("v") != PROTOCOL_VERSION:
        raise Reject("version", f"version {m.get('v')!r}")
    if m.get("fleet") != fleet:
        raise Reject("fleet", f"fleet {m.get('fleet')!r}")


def decode(payload: bytes, *, fleet: str, n_senders: int, shape: tuple[int, ...],
           key: bytes | None = None) -> Envelope:
    """Decode and validate one envelope (first its HMAC tag, with a fleet ``key``). Raises :class:`Reject`.

    The checks, in this order: the tag; the map; ``v``, ``fleet``; ``src`` (an integer, then in
    range); ``inc``, ``seq``, ``run``, ``k`` integers, ``run`` and ``k`` >= 0; ``t`` and ``sent``
    finite numbers; ``shape`` and ``data``; the shape and size; finite values. Written flat (no
    helper per field): every robot decodes every in-neighbour's estimate every tick.
    """
    m = _body(payload, key)
    get = m.get
    v = get("v")
    if type(v) is not int or v != PROTOCOL_VERSION:
        raise Reject("version", f"version {v!r}")
    if get("fleet") != fleet:
        raise Reject("fleet", f"fleet {get('fleet')!r}")
    src: Any = get("src")
    if type(src) is not int:  # msgpack gives int or bool: bool is no integer here
        raise Reject("malformed", "src is not an integer")
    if not 0 <= src < n_senders:
        raise Reject("sender", f"sender {src}")
    inc: Any = get("inc")
    seq: Any = get("seq")
    run: Any = get("run")
    k: Any = get("k")
    if type(inc) is not int or type(seq) is not int or type(run) is not int or type(k) is not int:
        for name in ("inc", "seq", "run", "k"):
            _int(m, name)  # raises for the first that is not
    if run < 0 or k < 0:
        raise Reject("malformed", "run or k is negative")
    t: Any = get("t")
    sent: Any = get("sent")
    if type(t) is not float or type(sent) is not float or not (_isfinite(t) and _isfinite(sent)):
        for name, x in (("t", t), ("sent", sent)):
            if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
                raise Reject("malformed", f"{name} is not a finite number")
    got_shape: Any = get("shape")
    data: Any = get("data")
    if type(data) is not bytes or type(got_shape) is not list:
        if not isinstance(data, bytes) or not isinstance(got_shape, list):
            raise Reject("malformed", "missing shape or data")
    if len(data) != 8 * math.prod(shape) or tuple(got_shape) != tuple(shape):
        raise Reject("shape", f"shape {got_shape} with {len(data)} bytes, expected {list(shape)}")
    if not all_finite_f64le(data):
        raise Reject("nonfinite", f"from robot {src}")
    arr = np.ndarray(shape, _F64LE, data)  # read-only, over the payload's bytes
    return Envelope(fleet, src, inc, seq, float(t), arr if _NATIVE_F64 else arr.astype(np.float64),
                    float(sent), k, run)


_isfinite = math.isfinite
_NATIVE_F64 = _F64LE == np.dtype(np.float64)
"""float64 is little-endian here: the received array is used as it is (no copy)."""

# A little-endian float64 is an infinity or a NaN exactly when its 11 exponent bits are all
# ones: the low 7 bits of its byte 7 and the high 4 bits of its byte 6.
_EXP_HI = bytes(int(b & 0x7F == 0x7F) for b in range(256))
_EXP_LO = bytes(int(b & 0xF0 == 0xF0) for b in range(256))


def all_finite_f64le(data: bytes) -> bool:
    """Are all the little-endian float64 values in ``data`` (a multiple of 8 bytes) finite?

    The same answer as ``np.isfinite(np.frombuffer(data, "<f8")).all()``, from two byte
    translations and an AND: no numpy call, whose first use in a tick costs tens of µs on a
    busy machine (its code is out of the caches after the robot slept; docs/benchmarks.md)."""
    hi = int.from_bytes(data[7::8].translate(_EXP_HI), "little")
    return not hi or not (hi & int.from_bytes(data[6::8].translate(_EXP_LO), "little"))


# -- control messages -------------------------------------------------------------------------

def encode_control(kind: str, fleet: str, run: int, fields: dict[str, Any], key: bytes | None = None) -> bytes:
    """A control message ``{v, kind, fleet, run, **fields}``, sealed with the fleet ``key``."""
    body = {"v": PROTOCOL_VERSION, "kind": kind, "fleet": fleet, "run": int(run), **fields}
    return auth.seal(key, msgpack.packb(body, use_bin_type=True))


def decode_control(payload: bytes, kind: str, fleet: str, key: bytes | None = None,
                   run: int | None = None) -> dict[str, Any]:
    """The fields of a control message of ``kind`` for ``fleet``; with ``run``, it must be that run's
    (else ``replay``). Raises :class:`Reject`."""
    m = _body(payload, key)
    _version_and_fleet(m, fleet)
    if m.get("kind") != kind:
        raise Reject("malformed", f"kind {m.get('kind')!r}, expected {kind!r}")
    got = _int(m, "run")
    if run is not None and got != run:
        raise Reject("replay", f"run {got:x}, not {run:x}")
    return m


def window_reject(sent_ns: int, now_ns: int, window_s: float = CONTROL_WINDOW_S) -> Reject | None:
    """``replay`` if a control message was sent more than ``window_s`` before ``now_ns`` (both wall
    clock, ns since the epoch), ``future`` if more than that after; None within the window."""
    age = (now_ns - sent_ns) * 1e-9
    if age > window_s:
        return Reject("replay", f"sent {age:.3g} s ago")
    if age < -window_s:
        return Reject("future", f"sent {-age:.3g} s ahead of our clock")
    return None
