"""The pure link model on a virtual clock: exact timings, determinism, queues, duplex, MTU, loss."""

from __future__ import annotations

import dataclasses
import math

import pytest

from services.link_emu.profiles import PRESETS, load_presets, load_profile
from services.link_emu.shaper import NS, LinkProfile, LinkShaper, LossModel
from services.link_emu.windows import DepthSurfacing, WindowSchedule
from shared.config import ConfigError

S = NS  # one second in ns


def prof(**kw: object) -> LinkProfile:
    base: dict[str, object] = dict(name="test", up_rate_bps=64.0, down_rate_bps=64.0)
    base.update(kw)
    return LinkProfile(**base)  # type: ignore[arg-type]


def binomial_99(n: int, p: float) -> tuple[float, float]:
    """Normal approximation of the two-sided 99 % interval of a binomial proportion."""
    half = 2.576 * math.sqrt(p * (1 - p) / n)
    return p - half, p + half


def test_serialisation_delay_is_exactly_8b_over_r_plus_propagation() -> None:
    p = prof(range_m=300.0, sound_speed_mps=1500.0)
    sh = LinkShaper(p)
    sh.offer("up", "k", b"x" * 16, 0)
    assert sh.advance(2 * S + 200_000_000 - 1) == []  # 16 B @ 64 bit/s = 2 s, + 0.2 s of water
    (d,) = sh.advance(2 * S + 200_000_000)
    assert d.delivered_ns == 2 * S + 200_000_000
    assert d.payload == b"x" * 16 and d.direction == "up" and d.key == "k"
    lo, mean, hi = p.expected_latency_s("up", 16)
    assert lo == mean == hi == pytest.approx(2.2)


def test_back_to_back_messages_queue_behind_each_other() -> None:
    sh = LinkShaper(prof(up_rate_bps=800.0))
    for i in range(3):
        sh.offer("up", f"k{i}", b"y" * 100, 0)  # 1 s each at 800 bit/s
    got = sh.run_until_idle()
    assert [d.delivered_ns for d in got] == [1 * S, 2 * S, 3 * S]
    assert [d.key for d in got] == ["k0", "k1", "k2"]


def test_preamble_and_header_count_per_fragment() -> None:
    p = prof(up_rate_bps=80.0, up_mtu_b=32, preamble_s=0.5, header_b=4)
    sh = LinkShaper(p)
    sh.offer("up", "k", bytes(range(100)), 0)
    (d,) = sh.run_until_idle()
    # fragments 32, 32, 32, 4 -> 4 preambles + 8 * (100 + 4 * 4) / 80 s
    assert d.fragments == 4
    assert d.delivered_ns == 4 * S // 2 + round(8 * 116 * S / 80)
    assert d.payload == bytes(range(100))


def test_same_seed_same_deliveries_other_seed_differs() -> None:
    p = prof(up_rate_bps=1000.0, up_mtu_b=16, jitter_s=0.5, loss=LossModel(kind="bernoulli", p=0.2))

    def run(seed: int) -> list[tuple[str, int]]:
        sh = LinkShaper(p, seed)
        got = []
        for i in range(60):
            got += sh.advance(i * S // 4)
            sh.offer("up", f"m{i}", bytes([i]) * (10 + i), i * S // 4)
        return [(d.key, d.delivered_ns) for d in got + sh.run_until_idle()]

    assert run(7) == run(7)
    assert run(7) != run(8)


def test_queue_bound_drop_new() -> None:
    sh = LinkShaper(prof(queue_limit_n=3, drop_policy="drop_new"))
    reasons = [sh.offer("up", f"k{i}", b"z" * 8, 0) for i in range(5)]
    assert reasons == [None, None, None, "queue_full", "queue_full"]
    assert [d.key for d in sh.run_until_idle()] == ["k0", "k1", "k2"]
    assert [x.reason for x in sh.take_drops()] == ["queue_full", "queue_full"]


def test_queue_bound_drop_oldest_never_evicts_the_message_on_air() -> None:
    sh = LinkShaper(prof(queue_limit_n=2, drop_policy="drop_oldest", up_mtu_b=4))
    sh.offer("up", "k0", b"z" * 8, 0)
    sh.advance(1)  # k0 is on air now
    for i in range(1, 4):
        sh.offer("up", f"k{i}", b"z" * 8, 1)
    assert [d.key for d in sh.run_until_idle()] == ["k0", "k3"]
    assert sorted(x.key for x in sh.take_drops()) == ["k1", "k2"]


def test_queue_bound_bytes() -> None:
    sh = LinkShaper(prof(queue_limit_b=20, drop_policy="drop_new"))
    assert sh.offer("up", "a", b"1" * 12, 0) is None
    assert sh.offer("up", "b", b"2" * 12, 0) == "queue_full"
    assert sh.offer("up", "c", b"3" * 21, 0) == "too_large"


def test_lowest_priority_is_evicted_and_plans_overtake_telemetry() -> None:
    sh = LinkShaper(prof(queue_limit_n=2, drop_policy="drop_lowest_priority"))
    sh.offer("up", "tele0", b"t" * 8, 0, priority=1)
    sh.advance(1)  # tele0 on air (1 s)
    sh.offer("up", "tele1", b"t" * 8, 1, priority=1)
    sh.offer("up", "tele2", b"t" * 8, 2, priority=1)
    assert sh.offer("up", "plan", b"p" * 8, 3, priority=0) is None  # evicts the newest telemetry
    assert sh.offer("up", "tele3", b"t" * 8, 4, priority=1) == "queue_full"  # nothing less important
    got = sh.run_until_idle()
    assert [d.key for d in got] == ["tele0", "plan", "tele1"]
    assert [(x.key, x.reason) for x in sh.take_drops()] == [("tele2", "queue_full"), ("tele3", "queue_full")]


def test_priority_preempts_at_fragment_boundary() -> None:
    sh = LinkShaper(prof(up_mtu_b=8))
    sh.offer("up", "big", b"b" * 80, 0, priority=1)  # 10 fragments of 1 s
    sh.advance(int(2.5 * S))
    sh.offer("up", "plan", b"p" * 8, int(2.5 * S), priority=0)
    got = sh.run_until_idle()
    assert [(d.key, d.delivered_ns) for d in got] == [("plan", 4 * S), ("big", 11 * S)]


def test_half_duplex_one_direction_at_a_time() -> None:
    p = prof(
        half_duplex=True, range_m=1500.0, sound_speed_mps=1500.0, turnaround_s=0.25, up_mtu_b=8, down_mtu_b=8
    )
    sh = LinkShaper(p, record_transmissions=True)
    sh.offer("up", "u", b"u" * 24, 0, priority=0)
    sh.offer("down", "d", b"d" * 24, 0, priority=0)
    got = {d.key: d.delivered_ns for d in sh.run_until_idle()}
    tx = sh.transmissions
    for a in tx:  # no fragment is sent while one of the other direction is on air or in the water
        for b in tx:
            if a.direction != b.direction and a.start_ns < b.start_ns:
                assert b.start_ns >= a.arrival_ns + 250_000_000
    assert got["u"] == 4 * S  # up was offered first in id order: 3 fragments + 1 s of water
    assert got["d"] == got["u"] + 250_000_000 + 4 * S
    # Full duplex: the two directions overlap and both arrive after 4 s.
    full = LinkShaper(dataclasses.replace(p, half_duplex=False))
    full.offer("up", "u", b"u" * 24, 0)
    full.offer("down", "d", b"d" * 24, 0)
    assert {d.key: d.delivered_ns for d in full.run_until_idle()} == {"u": 4 * S, "d": 4 * S}


def test_message_over_mtu_arrives_whole_or_not_at_all() -> None:
    p = prof(up_rate_bps=10_000.0, up_mtu_b=16, loss=LossModel(kind="bernoulli", p=0.05))
    sh = LinkShaper(p, 3, record_transmissions=True)
    payloads, got = {}, []
    for i in range(300):
        payload = bytes((i + j) % 256 for j in range(50 + i % 40))
        payloads[f"m{i}"] = payload
        got += sh.advance(i * S)
        sh.offer("up", f"m{i}", payload, i * S)
    got += sh.run_until_idle()
    lost_ids = {t.msg_id for t in sh.transmissions if t.lost}
    assert 0 < len(lost_ids) < 300
    assert len(got) == 300 - len(lost_ids)
    for d in got:
        assert d.payload == payloads[d.key]
    drops = sh.take_drops()
    assert len(drops) == len(lost_ids) and {x.reason for x in drops} == {"lost"}


def test_bernoulli_loss_within_binomial_interval() -> None:
    p = prof(up_rate_bps=1e6, loss=LossModel(kind="bernoulli", p=0.1))
    sh = LinkShaper(p, 11)
    n, got = 5000, []
    for i in range(n):
        got += sh.advance(i * 1_000_000)
        sh.offer("up", "k", b"q" * 10, i * 1_000_000)
    got += sh.run_until_idle()
    lo, hi = binomial_99(n, 0.1)
    assert lo <= 1 - len(got) / n <= hi


def test_gilbert_elliott_mean_loss_and_burst_length() -> None:
    loss = LossModel(
        kind="gilbert_elliott", p_good_to_bad=0.02, p_bad_to_good=0.25, loss_good=0.0, loss_bad=1.0
    )
    sh = LinkShaper(prof(up_rate_bps=1e6, loss=loss), 5, record_transmissions=True)
    n = 20000
    for i in range(n):
        sh.advance(i * 100_000)
        sh.offer("up", "k", b"g", i * 100_000)
    sh.run_until_idle()
    flags = [t.lost for t in sh.transmissions]
    runs, cur = [], 0
    for f in flags:
        if f:
            cur += 1
        elif cur:
            runs.append(cur)
            cur = 0
    assert sum(flags) / n == pytest.approx(loss.mean_loss(), rel=0.15)
    assert sum(runs) / len(runs) == pytest.approx(loss.mean_bad_run(), rel=0.15)  # bursts, not independent
    assert loss.mean_bad_run() == 4.0


def test_arq_retransmits_and_costs_round_trips() -> None:
    p = prof(
        up_rate_bps=800.0,
        range_m=750.0,
        sound_speed_mps=1500.0,
        retransmit_max=3,
        loss=LossModel(kind="bernoulli", p=0.3),
    )
    sh = LinkShaper(p, 2)
    got = []
    for i in range(200):
        got += sh.advance(i * 100 * S)
        sh.offer("up", f"k{i}", b"a" * 100, i * 100 * S)
    got += sh.run_until_idle()
    assert len(got) > 195  # per-message loss 0.3^4 = 0.8 %
    for d in got:
        # each attempt: 1 s airtime + 1 s ack wait; the last attempt ends at arrival (0.5 s of water)
        assert d.latency_s == pytest.approx(2.0 * d.retransmits + 1.5)
    assert any(d.retransmits for d in got)


def test_link_down_queues_then_crosses_or_drops_by_policy() -> None:
    none, up = load_profile("none"), load_profile("tether")
    sh = LinkShaper(none, down_policy="queue")
    assert sh.offer("up", "req", b"r" * 100, 0) is None
    assert sh.run_until_idle(limit_ns=100 * S) == []
    assert sh.queue_depth("up") == 1
    sh.set_profile(up, 50 * S)
    (d,) = sh.advance(51 * S)
    assert d.key == "req" and d.latency_s == pytest.approx(50.0 + up.expected_latency_s("up", 100)[0])
    drop = LinkShaper(up, down_policy="drop")
    drop.offer("up", "a", b"a", 0)
    drop.offer("up", "b", b"b", 0)
    drop.advance(0)
    drop.set_profile(none, 0)
    assert drop.offer("up", "c", b"c", 0) == "link_down"
    assert {x.reason for x in drop.take_drops()} == {"link_down"}


def test_latest_supersedes_and_age_expires() -> None:
    sh = LinkShaper(prof(), max_age_s=5.0)
    for i in range(4):
        sh.advance(i)
        sh.offer("up", "tele", bytes([i]) * 8, i, latest=True)
    got = sh.run_until_idle()
    assert [d.payload for d in got] == [bytes([0]) * 8, bytes([3]) * 8]  # first went on air at once
    assert [x.reason for x in sh.take_drops()] == ["superseded", "superseded"]
    old = LinkShaper(prof(), max_age_s=1.5)
    for i in range(3):
        old.offer("up", f"k{i}", b"e" * 8, 0)
    assert [d.key for d in old.run_until_idle()] == ["k0", "k1"]  # k2 would start at 2 s > 1.5 s
    assert [x.reason for x in old.take_drops()] == ["expired"]


def test_every_preset_loads_and_a_lone_message_meets_its_model() -> None:
    presets = load_presets()
    assert set(presets) == set(PRESETS)
    for name, p in presets.items():
        if not p.is_up("up"):
            continue
        lossless = dataclasses.replace(p, loss=LossModel())
        for seed in range(5):
            sh = LinkShaper(lossless, seed)
            sh.offer("up", "k", b"m" * 300, 0)
            (d,) = sh.run_until_idle()
            lo, _, hi = p.expected_latency_s("up", 300)
            assert lo - 1e-9 <= d.latency_s <= hi + 1e-9, name


def test_profile_files_reject_unknown_fields_and_negative_rates(tmp_path) -> None:  # type: ignore[no-untyped-def]
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nup_rate_bps = 10.0\nwarp_factor = 9\n')
    with pytest.raises(ConfigError, match="warp_factor"):
        load_profile(str(bad))
    neg = tmp_path / "neg.toml"
    neg.write_text("up_rate_bps = -5.0\n")
    with pytest.raises(ConfigError, match="up_rate_bps"):
        load_profile(str(neg))
    lossy = tmp_path / "lossy.toml"
    lossy.write_text("[loss]\nkind = 'bernoulli'\np = 1.5\n")
    with pytest.raises(ConfigError, match="loss.p"):
        load_profile(str(lossy))
    with pytest.raises(ConfigError, match="unknown link profile"):
        load_profile("acoustic_warp")
    custom = tmp_path / "harbour.toml"
    custom.write_text('base = "acoustic_psk_mid"\nrange_m = 300.0\n[loss]\np = 0.3\n')
    p = load_profile(str(custom))
    assert p.name == "harbour" and p.range_m == 300.0 and p.loss.p == 0.3 and p.up_rate_bps == 1300.0


def test_surface_windows_and_depth_hysteresis() -> None:
    w = WindowSchedule([(10.0, 20.0), (0.0, 5.0)])
    assert w.surfaced(0.0) and w.surfaced(4.99) and not w.surfaced(5.0) and w.surfaced(10.0)
    assert w.next_window_s(6.0) == 4.0 and w.next_window_s(3.0) == 0.0 and w.next_window_s(25.0) is None
    with pytest.raises(ConfigError):
        WindowSchedule([(5.0, 5.0)])
    d = DepthSurfacing(0.3, 0.1)
    assert [d.update(x) for x in (1.5, 0.29, 0.35, 0.41, 0.2, float("nan"))] == [
        False,
        True,
        True,
        False,
        True,
        True,
    ]


@pytest.mark.parametrize("name", [n for n in PRESETS if n != "none"])
@pytest.mark.parametrize("size_b", [20, 61, 300, 1400])
def test_the_budget_a_sender_sizes_by_is_the_models_expected_latency(name: str, size_b: int) -> None:
    p = load_profile(name)
    lossless = dataclasses.replace(p, loss=LossModel())
    for d in ("up", "down"):
        assert lossless.budget(d).delivery_s(size_b) == pytest.approx(
            lossless.expected_latency_s(d, size_b)[1], abs=1e-6
        )
        # With ARQ, loss adds the expected retries; without, a lost frame loses the message (no time added).
        assert p.budget(d).delivery_s(size_b) >= lossless.budget(d).delivery_s(size_b)
    assert p.budget("up").frames(size_b) == len(p.fragments("up", size_b))
    assert math.isinf(load_profile("none").budget("down").delivery_s(size_b))


def test_only_the_surface_radio_and_the_tether_are_wide() -> None:
    assert {n for n, p in load_presets().items() if p.wide} == {"surface_wifi", "tether"}


def test_budget_with_retries_matches_the_shaper_on_average() -> None:
    p = dataclasses.replace(load_profile("acoustic_psk_mid"), jitter_s=0.0)  # Bernoulli 10 %, 2 retries
    size = 300
    sh = LinkShaper(p, 5)
    gap = round((p.expected_latency_s("up", size)[2] * 4 + 1) * S)
    got = []
    for i in range(1000):
        got += sh.advance(i * gap)
        sh.offer("up", "k", b"\x00" * size, i * gap)
    got += sh.run_until_idle()
    lat = [d.latency_s for d in got]
    assert len(lat) > 990 and abs(sum(lat) / len(lat) - p.budget("up").delivery_s(size)) < 0.1  # s, of 6.6 s
