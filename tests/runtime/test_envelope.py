import math
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from runtime import envelope
from runtime.envelope import Reject
from runtime.inbox import Inbox

SHAPE = (5, 2)


def _msg(**over: object) -> bytes:
    m = {"v": 2, "fleet": "f", "run": 0, "src": 1, "inc": 9, "seq": 1, "k": 1, "t": 0.3, "sent": 0.0,
         "shape": [5, 2], "data": np.arange(10, dtype="<f8").tobytes()}
    m.update(over)
    return msgpack.packb(m, use_bin_type=True)


@given(st.lists(st.floats(allow_nan=False, allow_infinity=False, width=64), min_size=10, max_size=10),
       st.integers(0, 4), st.integers(0, 2**63 - 1), st.integers(0, 2**63 - 1), st.integers(0, 2**63 - 1),
       st.integers(0, 2**63 - 1))
def test_round_trip_is_exact(values: list[float], src: int, inc: int, seq: int, k: int, run: int) -> None:
    data = np.array(values).reshape(SHAPE)
    env = envelope.decode(envelope.encode("f", src, inc, seq, 1.5, data, tick=k, run=run), fleet="f", n_senders=5,
                          shape=SHAPE)
    assert (env.src, env.inc, env.seq, env.t, env.k, env.run) == (src, inc, seq, 1.5, k, run)
    assert np.array_equal(env.data, data)


@pytest.mark.parametrize(("payload", "reason"), [
    (b"\xc1garbage", "malformed"),
    (msgpack.packb([1, 2, 3]), "malformed"),
    (_msg(v=1), "version"),
    (_msg(v=3), "version"),
    (_msg(fleet="other"), "fleet"),
    (_msg(src=5), "sender"),
    (_msg(src=-1), "sender"),
    (_msg(shape=[5, 3]), "shape"),
    (_msg(data=b"\x00" * 8), "shape"),
    (_msg(data=np.full(10, math.nan).tobytes()), "nonfinite"),
    (_msg(data=np.array([0.0] * 9 + [math.inf]).tobytes()), "nonfinite"),
    (_msg(t="now"), "malformed"),
    (_msg(sent=math.inf), "malformed"),
    (_msg(v=True), "version"),
    (_msg(seq=1.5), "malformed"),
    (_msg(k=1.0), "malformed"),
    (_msg(k=-1), "malformed"),
    (_msg(k=None), "malformed"),
    (_msg(run=True), "malformed"),
    (_msg(run=-3), "malformed"),
])
def test_decode_rejects_with_reason(payload: bytes, reason: str) -> None:
    with pytest.raises(Reject) as exc:
        envelope.decode(payload, fleet="f", n_senders=5, shape=SHAPE)
    assert exc.value.reason == reason
    assert reason in envelope.REJECT_REASONS


def test_inbox_keeps_newest_counts_rejects_and_filters_age() -> None:
    box = Inbox("f", 5, SHAPE)
    assert box.offer(_msg(seq=2, k=2, t=0.6)) is not None
    assert box.offer(_msg(seq=2, k=2, t=0.6)) is None  # duplicate
    assert box.offer(_msg(seq=1, k=1, t=0.3)) is None  # older
    assert box.offer(_msg(seq=3, k=2, t=0.6)) is None  # a newer seq for a tick already accepted
    assert box.offer(_msg(inc=10, seq=1, k=3, t=0.9)) is not None  # restarted sender: new incarnation
    assert box.offer(_msg(data=np.full(10, math.nan).tobytes())) is None
    assert box.offer(_msg(src=2, seq=1), expected_src=3) is None  # wrong key
    assert box.rejected == {"stale": 3, "nonfinite": 1, "sender": 1}
    assert box.accepted == 2
    assert box.received == 7
    assert set(box.fresh((1, 2), now=3, max_age=1)) == {1}
    assert box.fresh((1,), now=5, max_age=1) == {}  # two ticks old
    assert set(box.fresh((1,), now=5, max_age=None)) == {1}


def test_max_age_in_whole_ticks() -> None:
    from runtime.inbox import max_age_ticks

    assert max_age_ticks(0.9, 0.3) == 3  # 0.9 / 0.3 = 3.0000000000000004
    assert max_age_ticks(3 * 0.1, 0.1) == 3  # 0.30000000000000004 / 0.1 = 3.0000000000000004
    assert max_age_ticks(0.7, 0.1) == 7  # 6.999999999999999
    assert max_age_ticks(0.25, 0.1) == 2
    assert max_age_ticks(math.inf, 0.1) is None


KEY = b"k" * 16


def test_fleet_key_signs_and_checks_every_envelope() -> None:
    from runtime import auth

    data = np.arange(10.0).reshape(SHAPE)
    signed = envelope.encode("f", 1, 9, 1, 0.3, data, key=KEY)
    assert len(signed) == len(envelope.encode("f", 1, 9, 1, 0.3, data)) + auth.TAG_BYTES
    assert np.array_equal(envelope.decode(signed, fleet="f", n_senders=5, shape=SHAPE, key=KEY).data, data)
    forged = envelope.encode("f", 1, 9, 1, 0.3, data, key=b"x" * 16)
    tampered = bytearray(signed)
    tampered[40] ^= 1
    for bad in (forged, bytes(tampered), envelope.encode("f", 1, 9, 1, 0.3, data), b"short"):
        with pytest.raises(Reject) as exc:
            envelope.decode(bad, fleet="f", n_senders=5, shape=SHAPE, key=KEY)
        assert exc.value.reason == "auth"
    with pytest.raises(Reject) as exc:  # a receiver without the key cannot read signed messages
        envelope.decode(signed, fleet="f", n_senders=5, shape=SHAPE)
    assert exc.value.reason == "malformed"
    box = Inbox("f", 5, SHAPE, key=KEY)
    assert box.offer(signed) is not None
    assert box.offer(forged) is None
    assert box.rejected == {"auth": 1}


def test_fault_injector_still_sees_the_send_time_of_signed_messages() -> None:
    signed = envelope.encode("f", 1, 9, 1, 0.3, np.zeros(SHAPE), sent=0.25, key=KEY)
    assert envelope.open_payload(signed).sent == 0.25
    assert envelope.open_payload(envelope.encode("f", 1, 9, 1, 0.3, np.zeros(SHAPE), sent=0.5)).sent == 0.5
    assert envelope.open_payload(b"\xc1").sent is None


def _count_unpacks(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls = [0]
    real = envelope.msgpack.unpackb

    def counting(*args: Any, **kw: Any) -> Any:
        calls[0] += 1
        return real(*args, **kw)

    monkeypatch.setattr(envelope.msgpack, "unpackb", counting)
    return calls


@pytest.mark.parametrize("key", [KEY, None], ids=["signed", "unsigned"])
def test_a_faulted_link_decodes_each_message_once(monkeypatch: pytest.MonkeyPatch, key: bytes | None) -> None:
    """With faults on, a message is unpacked once (by the fault layer), and the Inbox validates that
    map: the same verdicts as a message that never met the fault layer."""
    from runtime.faults import FaultySubscription
    from runtime.fields import parse_network_faults
    from runtime.transport.memory import MemoryBus

    bus = MemoryBus()
    faults = parse_network_faults({"loss": 1e-12}, "network", 5)  # on, and (for this seed) dropping nothing
    assert faults.enabled
    sub = FaultySubscription(bus.subscribe("k"), faults, sender=1, receiver=0, seed=1, clock=lambda: 100.0)
    good = [envelope.encode("f", 1, 9, s, 0.1 * s, np.full(SHAPE, s), key=key, tick=s) for s in range(5)]
    for p in good:
        bus.publish("k", p)
    bus.publish("k", b"\xc1 garbage")
    calls = _count_unpacks(monkeypatch)
    box = Inbox("f", 5, SHAPE, key=key)
    delivered = sub.drain()
    kept = [box.offer(p) for p in delivered]
    assert calls[0] == len(good) + 1  # one unpack per message, none in the Inbox
    assert sum(e is not None for e in kept) == len(good)
    assert box.rejected == ({"auth": 1} if key is not None else {"malformed": 1})
    # A forged tag or a signed message for an unsigned receiver are still refused, after one unpack.
    if key is not None:
        forged = bytearray(good[0])
        forged[-1] ^= 1
        assert Inbox("f", 5, SHAPE, key=key).offer(envelope.open_payload(bytes(forged))) is None
    else:
        signed = envelope.encode("f", 1, 9, 9, 0.9, np.zeros(SHAPE), key=KEY, tick=9)
        box2 = Inbox("f", 5, SHAPE)
        assert box2.offer(envelope.open_payload(signed)) is None
        assert box2.rejected == {"malformed": 1}


def test_fleet_keys_load_from_file_or_environment(tmp_path, monkeypatch) -> None:
    from runtime import auth
    from runtime.errors import FleetError

    f = tmp_path / "key"
    f.write_bytes(b"0123456789abcdef\n")
    assert auth.load_key(f) == b"0123456789abcdef"
    monkeypatch.setenv("FLEET_KEY", "fedcba9876543210")
    assert auth.load_key() == b"fedcba9876543210"
    monkeypatch.delenv("FLEET_KEY")
    assert auth.load_key() is None
    f.write_bytes(b"short")
    with pytest.raises(FleetError, match="at least 16 bytes"):
        auth.load_key(f)


def test_lateness_histogram_percentiles_in_constant_memory() -> None:
    from runtime.agent import LatenessHistogram

    rng = np.random.default_rng(1)
    values = rng.exponential(0.002, 100_000)
    h = LatenessHistogram()
    for v in values:
        h.add(float(v))
    assert h.n == 100_000
    for q in (50, 99):
        assert abs(h.percentile(q) - np.percentile(values, q)) <= 2 * LatenessHistogram.BIN_S
    assert h.max == values.max()
    h.add(5.0)  # beyond the bins: the maximum is still exact
    assert h.max == 5.0



def test_the_finiteness_check_on_bytes_is_numpys() -> None:
    # Every value of the two bytes that hold the exponent (and the sign and top mantissa bits),
    # the other six bytes random: infinities, NaNs of many payloads, subnormals, normals.
    rng = np.random.default_rng(5)
    b6, b7 = np.meshgrid(np.arange(256, dtype=np.uint8), np.arange(256, dtype=np.uint8))
    values = rng.integers(0, 256, size=(256 * 256, 8), dtype=np.uint8)
    values[:, 6], values[:, 7] = b6.ravel(), b7.ravel()
    finite = np.isfinite(values.view("<f8").ravel())
    assert 0 < finite.sum() < len(finite)
    for i in range(0, len(values), 4096):  # whole blocks: the answer for many values at once
        block = values[i:i + 4096]
        assert envelope.all_finite_f64le(block.tobytes()) == bool(finite[i:i + 4096].all())
    for v, fin in zip(values[::7], finite[::7], strict=True):  # and value by value
        assert envelope.all_finite_f64le(v.tobytes()) == bool(fin), v
