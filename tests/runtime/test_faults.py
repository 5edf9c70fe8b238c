import math
from statistics import NormalDist

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from runtime.envelope import encode
from runtime.errors import MissionError
from runtime.faults import (
    DROP_REASONS,
    Delay,
    FaultyTransport,
    GilbertElliott,
    LinkModel,
    LinkRule,
    NetworkFaults,
    Partition,
    est_sender,
    measured_vs_configured,
)
from runtime.fields import parse_network_faults
from runtime.keys import alive_key, est_key
from runtime.transport.memory import MemoryBus, MemorySubscription

FLEET = "f"
T = 0.1  # [s] sample time of the simulated traffic


def only(model: LinkModel) -> NetworkFaults:
    return NetworkFaults((LinkRule(model),))


class Net:
    """Robot ``receiver`` listening to some senders through a FaultyTransport on a MemoryBus.

    Ticks like the lockstep simulator: at tick k the receiver drains at clock k*T,
    then every sender publishes its message k stamped sent = k*T.
    """

    def __init__(self, faults: NetworkFaults, *, seed: int = 7, senders: tuple[int, ...] = (0,),
                 receiver: int = 1) -> None:
        self.bus = MemoryBus(depth=1 << 16)
        self.now = 0.0
        self.tx = FaultyTransport(self.bus, faults, receiver=receiver, seed=seed,
                                  clock=lambda: self.now, sender_of=est_sender(FLEET))
        self.subs = {j: self.tx.subscribe(est_key(FLEET, j)) for j in senders}

    def send(self, j: int, seq: int, sent: float) -> None:
        self.bus.publish(est_key(FLEET, j), encode(FLEET, j, 1, seq, sent, np.zeros(2), sent=sent))

    def run(self, n: int, extra: int = 0) -> dict[int, list[tuple[int, int]]]:
        """Send n messages per sender; per sender, the (tick, seq) of every delivery."""
        got: dict[int, list[tuple[int, int]]] = {j: [] for j in self.subs}
        for k in range(n + extra):
            self.now = k * T
            for j, sub in self.subs.items():
                got[j].extend((k, msgpack.unpackb(p)["seq"]) for p in sub.drain())
            if k < n:
                for j in self.subs:
                    self.send(j, k, k * T)
        return got


def seqs(deliveries: list[tuple[int, int]]) -> list[int]:
    return [s for _, s in deliveries]


# ----------------------------------------------------------------------------- identity


def test_no_faults_is_the_identity() -> None:
    faults = parse_network_faults(None, "network", 3)
    assert not faults.enabled
    assert not parse_network_faults({"loss": 0.0, "links": [{"window": [1, 2], "duplicate": 0}]},
                                    "network", 3).enabled
    net = Net(faults)
    payloads = [encode(FLEET, 0, 1, k, k * T, np.arange(2.0), sent=k * T) for k in range(5)]
    payloads += [b"\xc1garbage", msgpack.packb([1, 2])]
    for p in payloads:
        net.bus.publish(est_key(FLEET, 0), p)
    net.now = -100.0  # even a clock behind the senders holds nothing back
    assert net.subs[0].drain() == payloads
    assert net.subs[0].stats()["offered"] == net.subs[0].stats()["delivered"] == 7


def test_unfaulted_keys_and_publish_pass_through() -> None:
    net = Net(only(LinkModel(loss=1.0)))
    plain = net.tx.subscribe(alive_key(FLEET, 0))
    assert isinstance(plain, MemorySubscription)  # the inner subscription itself
    net.tx.publish(alive_key(FLEET, 0), b"hello")
    assert plain.drain() == [b"hello"]
    assert est_sender(FLEET)(est_key(FLEET, 12)) == 12
    assert est_sender(FLEET)(est_key("other", 3)) is None
    assert est_sender(FLEET)(alive_key(FLEET, 3)) is None


def test_payload_without_a_sent_time_is_passed_through_untouched() -> None:
    net = Net(only(LinkModel(loss=1.0, delay=Delay(5.0))))
    bad = [b"\xc1", msgpack.packb([1.0]), msgpack.packb({"sent": float("nan")}),
           msgpack.packb({"sent": True}), msgpack.packb({"t": 1.0})]
    for p in bad:
        net.bus.publish(est_key(FLEET, 0), p)
    net.send(0, 0, 0.0)
    assert net.subs[0].drain() == bad  # the good one is lost (loss = 1)
    s = net.subs[0].stats()
    assert (s["unparsed"], s["offered"], s["delivered"], s["dropped"]["loss"]) == (5, 6, 5, 1)


# ----------------------------------------------------------------------------- determinism


def test_same_seed_same_pattern_different_seed_different() -> None:
    model = LinkModel(loss=0.2, burst=GilbertElliott(0.05, 0.3), duplicate=0.1,
                      delay=Delay(0.1, 0.25, "uniform"))
    runs = [Net(only(model), seed=s, senders=(0, 2)).run(400, extra=10) for s in (11, 11, 12)]
    assert runs[0] == runs[1]  # every delivery: which message, at which tick, in which order
    assert runs[0][0] != runs[2][0]
    assert runs[0][0] != runs[0][2]  # each link has its own stream
    assert seqs(runs[0][0]) != sorted(seqs(runs[0][0]))  # the pattern has reordering in it


@pytest.mark.parametrize("cut", ["window", "partition"])
def test_a_window_leaves_the_pattern_outside_it_unchanged(cut: str) -> None:
    base = LinkModel(loss=0.3, duplicate=0.2, burst=GilbertElliott(0.1, 0.3, loss_bad=0.9))
    plain = Net(only(base)).run(300, extra=1)[0]
    if cut == "window":
        off = LinkRule(LinkModel(loss=1.0, burst=base.burst), window=(10.0, 20.0))
        faults = NetworkFaults((LinkRule(base), off))
    else:
        faults = NetworkFaults((LinkRule(base),), (Partition((10.0, 20.0), (frozenset({0}),)),))
    got = Net(faults).run(300, extra=1)[0]
    # Every message draws the same numbers and the burst chain keeps stepping in the window.
    assert [d for d in got if d[1] < 100 or d[1] >= 200] == \
        [d for d in plain if d[1] < 100 or d[1] >= 200]
    assert not [d for d in got if 100 <= d[1] < 200]


# ----------------------------------------------------------------------------- loss


def test_bernoulli_loss_rate_matches() -> None:
    n, p = 20_000, 0.1
    net = Net(only(LinkModel(loss=p)))
    got = net.run(n, extra=1)[0]
    measured = 1 - len(got) / n
    # Losses are iid Bernoulli(p): the fraction has sd sqrt(p(1-p)/n) = 0.0021, and a
    # 4-sd band is missed with probability 6e-5 for any seed.
    assert abs(measured - p) < 4 * math.sqrt(p * (1 - p) / n)
    assert seqs(got) == sorted(seqs(got))  # no delay, no reordering
    s = net.subs[0].stats()
    assert s["dropped"] == {"partition": 0, "loss": n - len(got), "burst": 0}
    assert s["delayed"] == s["duplicated"] == s["held"] == 0


def loss_runs(delivered: list[int], n: int) -> list[int]:
    lost = np.ones(n, dtype=bool)
    lost[delivered] = False
    runs, run = [], 0
    for x in lost:
        if x:
            run += 1
        elif run:
            runs.append(run)
            run = 0
    return runs + ([run] if run else [])


def test_gilbert_elliott_loss_is_bursty_with_the_stationary_mean() -> None:
    n = 20_000
    ge = GilbertElliott(p_gb=0.05, p_bg=0.3, loss_good=0.0, loss_bad=1.0)
    assert ge.stationary_loss == pytest.approx(0.05 / 0.35)
    got = seqs(Net(only(LinkModel(burst=ge))).run(n, extra=1)[0])
    measured = 1 - len(got) / n
    # The losses follow a two-state chain with eigenvalue lam = 1 - p_gb - p_bg = 0.65,
    # so the variance of their mean is pi(1-pi)/n * (1+lam)/(1-lam) (sd 0.0054); 4 sd.
    lam = 1 - ge.p_gb - ge.p_bg
    pi = ge.stationary_loss
    assert abs(measured - pi) < 4 * math.sqrt(pi * (1 - pi) / n * (1 + lam) / (1 - lam))
    runs = loss_runs(got, n)
    # Runs of loss are the chain's bad sojourns: geometric, mean 1/p_bg = 3.33, sd
    # sqrt(1-p_bg)/p_bg = 2.8, about n*pi*p_bg = 860 of them: sd of the mean 0.095; 4 sd.
    assert abs(np.mean(runs) - 1 / ge.p_bg) < 4 * math.sqrt(1 - ge.p_bg) / ge.p_bg / math.sqrt(len(runs))
    # Independent losses at the same rate would give runs of mean 1/(1-pi) = 1.17.
    assert np.mean(runs) > 2.5


def test_combined_loss_and_measured_vs_configured() -> None:
    n = 20_000
    model = LinkModel(loss=0.1, burst=GilbertElliott(0.02, 0.2, loss_good=0.05, loss_bad=0.7),
                      duplicate=0.05)
    expected = 1 - (1 - 0.1) * (1 - model.burst.stationary_loss)
    assert model.expected_loss == pytest.approx(expected)
    net = Net(only(model))
    net.run(n, extra=1)
    report = measured_vs_configured(net.tx.link_stats(), only(model), n * T)
    r = report["0->1"]
    assert r["expected_loss"] == pytest.approx(expected)
    assert r["expected_partition"] == 0.0 == r["measured_partition"]
    # Burst loss is correlated (lam = 0.78, variance factor ~8): a loose 0.025 band is > 4 sd.
    assert abs(r["measured_loss"] - expected) < 0.025
    assert abs(r["measured_duplicate"] - 0.05) < 4 * math.sqrt(0.05 * 0.95 / (0.7 * n))


# ----------------------------------------------------------------------------- delay, reordering


def test_constant_delay_holds_until_due() -> None:
    net = Net(only(LinkModel(delay=Delay(0.35))))
    got = net.run(50, extra=10)[0]
    # Sent at k*T, due at k*T + 0.35: the first drain at or after that is tick k + 4.
    assert got == [(k + 4, k) for k in range(50)]
    assert net.subs[0].stats()["delayed"] == 50


def test_delay_of_exactly_whole_periods_does_not_slip_a_tick() -> None:
    got = Net(only(LinkModel(delay=Delay(3 * T)))).run(200, extra=5)[0]
    assert got == [(k + 3, k) for k in range(200)]


def test_a_message_is_never_released_before_its_due_time() -> None:
    net = Net(only(LinkModel(delay=Delay(0.2, 0.15, "uniform"))))
    net.send(0, 0, 0.0)
    released = []
    for step in range(60):
        net.now = step * 0.01
        if net.subs[0].drain():
            released.append(net.now)
    assert len(released) == 1
    assert 0.05 - 1e-9 <= released[0] <= 0.35 + 0.01
    assert net.subs[0].held == 0


def test_jitter_wider_than_the_period_reorders_without_losing() -> None:
    n = 500
    got = Net(only(LinkModel(delay=Delay(0.3, 0.25)))).run(n, extra=10)[0]
    order = seqs(got)
    assert sorted(order) == list(range(n))  # nothing lost, nothing duplicated
    inversions = sum(a > b for a, b in zip(order, order[1:], strict=False))
    assert inversions > n // 10
    for tick, seq in got:  # each arrival within [sent + 0.05, sent + 0.55] (+ one tick)
        assert 0.05 - 1e-9 <= (tick - seq) * T < 0.55 + T


def test_jitter_narrower_than_the_period_keeps_order() -> None:
    order = seqs(Net(only(LinkModel(delay=Delay(0.2, 0.04)))).run(500, extra=10)[0])
    assert order == list(range(500))


@settings(max_examples=200, deadline=None)
@given(mean=st.floats(0, 10), jitter=st.floats(0, 10), dist=st.sampled_from(["uniform", "normal", "exponential"]),
       u=st.floats(0, 1, exclude_max=True), v=st.floats(0, 1, exclude_max=True))
def test_delay_is_never_negative_and_monotone_in_the_draw(mean: float, jitter: float, dist: str,
                                                          u: float, v: float) -> None:
    d = Delay(mean, jitter, dist)
    a, b = d.sample(min(u, v)), d.sample(max(u, v))
    assert 0.0 <= a <= b
    assert math.isfinite(b)
    if dist == "uniform":
        assert max(0.0, mean - jitter) <= a
        assert b <= mean + jitter
    else:
        assert b >= (mean if dist == "exponential" else 0.0)


@pytest.mark.parametrize(("dist", "mean", "jitter", "expected"), [
    ("uniform", 0.3, 0.1, 0.3),
    ("uniform", 0.1, 0.3, 0.2),  # uniform on [0, 0.4]
    ("exponential", 0.1, 0.2, 0.3),
    # truncated normal: m + s phi(m/s) / Phi(m/s)
    ("normal", 0.1, 0.2, 0.1 + 0.2 * NormalDist().pdf(0.5) / NormalDist().cdf(0.5)),
    ("normal", 2.0, 0.1, 2.0),
])
def test_delay_distribution_means(dist: str, mean: float, jitter: float, expected: float) -> None:
    u = (np.arange(200_000) + 0.5) / 200_000  # midpoint quadrature of E[sample(U)]
    d = Delay(mean, jitter, dist)
    assert np.mean([d.sample(x) for x in u]) == pytest.approx(expected, rel=2e-3)


# ----------------------------------------------------------------------------- duplication


def test_duplication_rate_and_copies() -> None:
    n, p = 10_000, 0.1
    net = Net(only(LinkModel(duplicate=p)))
    got = seqs(net.run(n, extra=1)[0])
    copies = len(got) - n
    # Copies are iid Bernoulli(p) per message: 4 binomial standard deviations.
    assert abs(copies / n - p) < 4 * math.sqrt(p * (1 - p) / n)
    assert sorted(set(got)) == list(range(n))
    assert got == sorted(got)  # no delay: a copy arrives right after its original
    assert net.subs[0].stats()["duplicated"] == copies


def test_a_copy_has_its_own_delay() -> None:
    n = 400
    got = Net(only(LinkModel(duplicate=1.0, delay=Delay(0.5, 0.45)))).run(n, extra=12)[0]
    ticks: dict[int, list[int]] = {}
    for tick, seq in got:
        ticks.setdefault(seq, []).append(tick)
    assert all(len(v) == 2 for v in ticks.values())
    assert len(ticks) == n
    # Two independent uniform delays over 9 ticks land on the same tick about 1/9 of the time.
    apart = sum(a != b for a, b in ticks.values())
    assert apart > 0.75 * n


# ----------------------------------------------------------------------------- windows, partitions


def test_windows_switch_faults_on_and_off_per_link() -> None:
    faults = NetworkFaults((
        LinkRule(LinkModel()),
        LinkRule(LinkModel(loss=1.0), links=frozenset({(0, 1)}), window=(2.0, 4.0)),
        LinkRule(LinkModel(delay=Delay(1.0)), window=(6.0, 7.0)),
    ))
    assert faults.enabled
    assert faults.model_at(0, 1, 1.99).loss == 0.0
    assert faults.model_at(0, 1, 2.0).loss == 1.0
    assert faults.model_at(0, 1, 4.0).loss == 0.0
    assert faults.model_at(2, 1, 3.0).loss == 0.0
    got = Net(faults, senders=(0, 2)).run(100, extra=20)
    lost = set(range(100)) - set(seqs(got[0]))
    assert lost == set(range(20, 40))  # sent in [2, 4)
    assert set(seqs(got[2])) == set(range(100))
    for j in (0, 2):
        late = {s for tick, s in got[j] if tick - s > 1}
        assert late == set(range(60, 70))  # sent in [6, 7): due 10 ticks later


def test_last_matching_rule_wins() -> None:
    faults = NetworkFaults((
        LinkRule(LinkModel(loss=0.1)),
        LinkRule(LinkModel(loss=0.2), window=(0.0, 10.0)),
        LinkRule(LinkModel(loss=0.3), links=frozenset({(1, 0)}), window=(5.0, 6.0)),
    ))
    assert [faults.model_at(1, 0, t).loss for t in (4.0, 5.5, 10.0)] == [0.2, 0.3, 0.1]
    assert faults.model_at(0, 1, 5.5).loss == 0.2
    assert NetworkFaults(()).model_at(0, 1, 0.0) == LinkModel()


def test_partition_cuts_exactly_the_cross_group_links_in_its_window() -> None:
    n = 6
    part = Partition((3.0, 5.0), (frozenset({0, 1}), frozenset({2, 3})))  # 4, 5: the rest
    faults = NetworkFaults(partitions=(part,))
    group = {0: "a", 1: "a", 2: "b", 3: "b", 4: "c", 5: "c"}
    for j in range(n):
        for i in range(n):
            if i != j:
                assert faults.cut(j, i, 4.0) == (group[j] != group[i])
                assert not faults.cut(j, i, 2.99)
                assert not faults.cut(j, i, 5.0)
    for receiver in (0, 2, 4):
        senders = tuple(j for j in range(n) if j != receiver)
        got = Net(faults, senders=senders, receiver=receiver).run(80, extra=1)
        for j in senders:
            lost = set(range(80)) - set(seqs(got[j]))
            assert lost == (set(range(30, 50)) if group[j] != group[receiver] else set())


# ----------------------------------------------------------------------------- parsing

EXAMPLE = {
    "loss": 0.1,
    "burst": {"p_gb": 0.05, "p_bg": 0.3, "loss_bad": 0.8, "loss_good": 0.0},
    "delay": {"mean": 0.1, "jitter": 0.05, "dist": "uniform"},
    "duplicate": 0.01,
    "links": [
        {"edges": [[0, 1], [1, 2]], "loss": 0.5, "window": [20, 40]},
        {"window": [60, 70], "delay": {"mean": 1.0}},
        {"edges": [[3, 4]], "burst": None, "delay": None},
    ],
    "partitions": [{"window": [30, 45], "groups": [[0, 1], [2, 3, 4]]}],
}


def test_parse_the_documented_example() -> None:
    f = parse_network_faults(EXAMPLE, "network", 5)
    base = LinkModel(0.1, GilbertElliott(0.05, 0.3, 0.0, 0.8), Delay(0.1, 0.05, "uniform"), 0.01)
    assert f.rules[0] == LinkRule(base)
    assert f.model_at(0, 1, 25.0) == LinkModel(0.5, base.burst, base.delay, 0.01)  # inherits
    assert f.model_at(0, 1, 40.0) == base
    assert f.model_at(2, 1, 25.0) == base
    assert f.model_at(4, 0, 65.0) == LinkModel(0.1, base.burst, Delay(1.0), 0.01)
    assert f.model_at(3, 4, 65.0) == LinkModel(0.1, None, None, 0.01)
    assert f.cut(1, 2, 30.0)
    assert not f.cut(1, 0, 30.0)
    assert not f.cut(1, 2, 45.0)
    assert f.enabled


@pytest.mark.parametrize(("raw", "path", "words"), [
    ({"loss": 1.5}, "network.loss", "<= 1"),
    ({"loss": "lots"}, "network.loss", "'lots'"),
    ({"lose": 0.1}, "network.lose", "unknown field"),
    ({"burst": {"p_gb": 0.1}}, "network.burst.p_bg", "missing"),
    ({"burst": {"p_gb": 0.1, "p_bg": -0.2}}, "network.burst.p_bg", ">= 0"),
    ({"burst": {"p_gb": 0.1, "p_bg": 0.2, "bad": 1}}, "network.burst.bad", "unknown field"),
    ({"delay": {"mean": 0.1, "dist": "gamma"}}, "network.delay.dist", "uniform | normal | exponential"),
    ({"delay": {"jitter": 0.1}}, "network.delay.mean", "missing"),
    ({"delay": {"mean": -1}}, "network.delay.mean", ">= 0"),
    ({"delay": 3}, "network.delay", "a mapping"),
    ({"duplicate": True}, "network.duplicate", "finite number"),
    ({"links": {"loss": 1}}, "network.links", "a list"),
    ({"links": [{"edges": [[0, 9]], "loss": 1}]}, "network.links[0].edges[0]", "robot 9 does not exist"),
    ({"links": [{"edges": [], "loss": 1}]}, "network.links[0].edges", "non-empty"),
    ({"links": [{"window": [5, 2], "loss": 1}]}, "network.links[0].window", "0 <= t0 < t1"),
    ({"links": [{"window": [1], "loss": 1}]}, "network.links[0].window", "2 numbers"),
    ({"links": [{"loss": 0.5}, {"los": 1}]}, "network.links[1].los", "unknown field"),
    ({"partitions": [{"groups": [[0]]}]}, "network.partitions[0].window", "missing"),
    ({"partitions": [{"window": [0, 1], "groups": []}]}, "network.partitions[0].groups", "at least 1"),
    ({"partitions": [{"window": [0, 1], "groups": [[0, 1], [1, 2]]}]},
     "network.partitions[0].groups[1][0]", "already in another group"),
    ({"partitions": [{"window": [0, 1], "groups": [[0, 7]]}]},
     "network.partitions[0].groups[0][1]", "robot 7 does not exist (robots.count is 5)"),
    ({"partitions": [{"window": [0, 1], "groups": [[0]], "when": 1}]},
     "network.partitions[0].when", "unknown field"),
])
def test_parse_errors_name_the_field(raw: dict, path: str, words: str) -> None:
    with pytest.raises(MissionError) as err:
        parse_network_faults(raw, "network", 5)
    assert err.value.path == path
    assert words in str(err.value)


def test_constructors_reject_impossible_values() -> None:
    with pytest.raises(ValueError, match="loss"):
        LinkModel(loss=2.0)
    with pytest.raises(ValueError, match="p_bg"):
        GilbertElliott(0.1, -0.1)
    with pytest.raises(ValueError, match="jitter"):
        Delay(0.1, -1.0)
    with pytest.raises(ValueError, match="window"):
        Partition((2.0, 1.0), (frozenset({0}),))
    with pytest.raises(ValueError, match="two partition groups"):
        Partition((0.0, 1.0), (frozenset({0}), frozenset({0, 1})))


@given(p_gb=st.floats(0, 1), p_bg=st.floats(0, 1), lg=st.floats(0, 1), lb=st.floats(0, 1))
def test_stationary_loss_is_a_fixed_point_of_the_chain(p_gb: float, p_bg: float, lg: float,
                                                       lb: float) -> None:
    ge = GilbertElliott(p_gb, p_bg, lg, lb)
    q = ge.stationary_loss
    assert min(lg, lb) - 1e-12 <= q <= max(lg, lb) + 1e-12
    if p_gb + p_bg > 1e-6:
        pi_b = p_gb / (p_gb + p_bg)
        # one step of the chain leaves the stationary bad-state probability unchanged
        assert pi_b * (1 - p_bg) + (1 - pi_b) * p_gb == pytest.approx(pi_b, abs=1e-12)
        assert q == pytest.approx((1 - pi_b) * lg + pi_b * lb, abs=1e-12)


# ----------------------------------------------------------------------------- counters, cost


def test_link_stats_and_report_with_windows() -> None:
    faults = parse_network_faults({"links": [{"window": [0, 50], "loss": 0.2}],
                                   "partitions": [{"window": [50, 75], "groups": [[0]]}]}, "network", 3)
    net = Net(faults, senders=(0, 2))
    net.run(1000, extra=1)
    stats = net.tx.link_stats()
    assert set(stats) == {"0->1", "2->1"}
    for s in stats.values():
        assert s["offered"] == 1000
        assert s["offered"] == s["delivered"] + sum(s["dropped"][r] for r in DROP_REASONS) + s["held"]
    assert stats["2->1"]["dropped"]["partition"] == 0  # 1 and 2 are both in the rest group
    assert stats["0->1"]["dropped"]["partition"] == 250
    report = measured_vs_configured(stats, faults, 100.0)
    assert report["0->1"]["expected_partition"] == pytest.approx(0.25)
    assert report["0->1"]["measured_partition"] == pytest.approx(0.25)
    # loss 0.2 on half of the uncut time: 500 of 750 messages at risk, expected 0.2*500/750
    assert report["0->1"]["expected_loss"] == pytest.approx(0.2 * 50 / 75)
    assert report["2->1"]["expected_loss"] == pytest.approx(0.1)
    for r in report.values():
        # 500 messages at risk, each lost with p = 0.2: 4 sd of the lost count, per message offered
        assert abs(r["measured_loss"] - r["expected_loss"]) < 4 * math.sqrt(500 * 0.2 * 0.8) / 750


