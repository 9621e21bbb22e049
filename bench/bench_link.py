"""Link emulator figures: the shaper on a virtual clock against each preset's analytic model, and the
service's own per-message overhead on `tether` (in process, MemoryBus, against a bare publish).

Per preset P: configured rate vs measured goodput (saturated queue, no loss, no jitter) and its
error against the analytic goodput; mean one-way latency error against the model; measured message
loss against the analytic one with its binomial 99 % interval. Then Gilbert-Elliott bursts,
fragmentation, half-duplex ordering, a PlanRequest over acoustic_m64 and a Plan over iridium_sbd.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tempfile
import threading
import time
from pathlib import Path

from bench.common import median, percentile, record
from services.link_emu.profiles import load_presets, load_profile
from services.link_emu.service import LinkEmu, LinkEmuConfig
from services.link_emu.shaper import NS, Direction, LinkProfile, LinkShaper, LossModel
from shared import keys
from shared.bus import MemoryBus, ZenohBus
from shared.clock import SimClock
from shared.messages import Plan, PlanRequest, SubTask
from shared.wire import encode
from tests.support import bus_config, start_router, start_service, unique_prefix

MISSION = "Go to the farthest pillar while avoiding the middle one."


def ideal(p: LinkProfile, jitter: bool = False) -> LinkProfile:
    return dataclasses.replace(p, loss=LossModel(), jitter_s=p.jitter_s if jitter else 0.0)


def goodput(p: LinkProfile, d: Direction = "up") -> tuple[float, float]:
    """(measured, analytic) payload bit/s with a saturated queue of full-MTU messages."""
    size = p.mtu_b(d) or 1400
    n = min(p.queue_limit_n, 40)
    sh = LinkShaper(ideal(p))
    for i in range(n):
        sh.offer(d, f"k{i}", b"\x00" * size, 0)
    got = sh.run_until_idle()
    assert len(got) == n
    # Bits delivered after the first message, over the time between the first and last delivery.
    span_s = (got[-1].delivered_ns - got[0].delivered_ns) / NS
    measured = 8 * size * (n - 1) / span_s
    cycle_s = (p.airtime_ns(d, size) + p.arq_wait_ns()) / NS
    return measured, 8 * size / cycle_s


def latency_error_ms(p: LinkProfile, size_b: int, trials: int = 400) -> tuple[float, float]:
    """(mean measured - model mean, max |measured - model mean| - jitter/2) in ms over lone messages."""
    sh = LinkShaper(ideal(p, jitter=True), 1)
    lo, mean, hi = p.expected_latency_s("up", size_b)
    gap_ns = round((hi + 1) * NS)
    lat = []
    for i in range(trials):
        lat += [d.latency_s for d in sh.advance(i * gap_ns)]
        sh.offer("up", "k", b"\x01" * size_b, i * gap_ns)
    lat += [d.latency_s for d in sh.run_until_idle()]
    assert len(lat) == trials
    err = sum(lat) / trials - mean
    excess = max(abs(x - mean) for x in lat) - p.jitter_s / 2
    return err * 1e3, excess * 1e3


def ge_all_lost(loss: LossModel, attempts: int) -> float:
    """Long-run P(a one-fragment message loses all `attempts` tries) under Gilbert-Elliott.

    The chain steps once per attempt, so the state a message starts in depends on how the previous
    one ended: solve the two-state chain of message-start states, then average the loss over it.
    """
    if loss.kind != "gilbert_elliott":
        return loss.mean_loss() ** attempts
    a, b = loss.p_good_to_bad, loss.p_bad_to_good
    t = [[1 - a, a], [b, 1 - b]]
    lvec = [loss.loss_good, loss.loss_bad]
    nxt, lost = [[0.0, 0.0], [0.0, 0.0]], [0.0, 0.0]
    for s0 in (0, 1):
        alive = [1.0 if s == s0 else 0.0 for s in (0, 1)]
        for _ in range(attempts):
            new = [0.0, 0.0]
            for r in (0, 1):
                for s in (0, 1):
                    nxt[s0][s] += alive[r] * (1 - lvec[r]) * t[r][s]
                    new[s] += alive[r] * lvec[r] * t[r][s]
            alive = new
        lost[s0] = sum(alive)
        for s in (0, 1):
            nxt[s0][s] += alive[s]
    # Stationary distribution of the 2-state start chain.
    p01, p10 = nxt[0][1], nxt[1][0]
    pi_bad = p01 / (p01 + p10) if p01 + p10 > 0 else 0.0
    return (1 - pi_bad) * lost[0] + pi_bad * lost[1]


def loss_figures(p: LinkProfile, n: int = 4000) -> tuple[float, float, bool]:
    """(measured %, expected %, inside the binomial 99 % interval) for single-fragment messages."""
    size = min(p.mtu_b("up") or 64, 64)
    sh = LinkShaper(dataclasses.replace(p, jitter_s=0.0), 7)
    worst = (
        p.expected_latency_s("up", size)[2]
        + (p.retransmit_max + 1) * (p.airtime_ns("up", size) + p.arq_wait_ns()) / NS
    )
    gap_ns = round((worst + 1) * NS)
    delivered = 0
    for i in range(n):
        delivered += len(sh.advance(i * gap_ns))
        sh.offer("up", "k", b"\x02" * size, i * gap_ns)
    delivered += len(sh.run_until_idle())
    q = ge_all_lost(p.loss, p.retransmit_max + 1)
    measured = 1 - delivered / n
    half = 2.576 * math.sqrt(max(q * (1 - q), 1e-12) / n) + 0.5 / n
    return 100 * measured, 100 * q, abs(measured - q) <= half


def ge_bursts(p: LinkProfile, n: int = 40000) -> tuple[float, float, float]:
    """(measured mean burst of lost fragments, expected 1/p_bad_to_good, measured fragment loss %)."""
    sh = LinkShaper(dataclasses.replace(p, jitter_s=0.0, retransmit_max=0), 9, record_transmissions=True)
    step = max(1, p.airtime_ns("up", 8) + 1)
    for i in range(n):
        sh.advance(i * step)
        sh.offer("up", "k", b"g" * 8, i * step)
    sh.run_until_idle()
    runs, cur = [], 0
    for t in sh.transmissions:
        if t.lost:
            cur += 1
        elif cur:
            runs.append(cur)
            cur = 0
    lost = sum(t.lost for t in sh.transmissions)
    return sum(runs) / max(1, len(runs)), p.loss.mean_bad_run(), 100 * lost / len(sh.transmissions)


def fragmentation(p: LinkProfile, size_b: int, n: int = 2000) -> tuple[int, float, float, float]:
    """(fragments, measured loss % without ARQ, expected, measured loss % with the preset's ARQ)."""
    frags = len(p.fragments("up", size_b))
    out = []
    for arq in (0, max(p.retransmit_max, 2)):
        q = dataclasses.replace(p, retransmit_max=arq, jitter_s=0.0)
        sh = LinkShaper(q, 4)
        gap_ns = round((q.expected_latency_s("up", size_b)[2] * (arq + 2) + 1) * NS)
        got = 0
        for i in range(n):
            got += len(sh.advance(i * gap_ns))
            sh.offer("up", "k", b"\x03" * size_b, i * gap_ns)
        got += len(sh.run_until_idle())
        out.append(100 * (1 - got / n))
    expected = 100 * (1 - (1 - p.loss.mean_loss()) ** frags)
    return frags, out[0], expected, out[1]


def half_duplex(p: LinkProfile) -> tuple[int, float, float]:
    """(overlapping opposite transmissions, up latency s, down latency s) for simultaneous offers."""
    sh = LinkShaper(ideal(p), record_transmissions=True)
    sh.offer("up", "u", b"u" * 64, 0, priority=0)
    sh.offer("down", "d", b"d" * 64, 0, priority=0)
    got = {d.key: d.latency_s for d in sh.run_until_idle()}
    tx = sh.transmissions
    overlaps = sum(
        1
        for a in tx
        for b in tx
        if a.direction != b.direction and a.start_ns <= b.start_ns < a.arrival_ns + round(p.turnaround_s * NS)
    )
    return overlaps, got["u"], got["d"]


def lone_latency(p: LinkProfile, d: Direction, data: bytes) -> float:
    sh = LinkShaper(ideal(p))
    sh.offer(d, "k", data, 0)
    (got,) = sh.run_until_idle()
    return got.latency_s


def delivery_pct(p: LinkProfile, data: bytes, n: int = 100) -> float:
    sh = LinkShaper(dataclasses.replace(p, jitter_s=0.0), 12)
    gap_ns = round((p.expected_latency_s("up", len(data))[2] + 1) * NS)
    got = 0
    for i in range(n):
        got += len(sh.advance(i * gap_ns))
        sh.offer("up", "k", data, i * gap_ns)
    got += len(sh.run_until_idle())
    return 100 * got / n


def overhead_us_tether(n: int = 2000, repeats: int = 5) -> tuple[float, float]:
    """(median µs per message through the service's poll on tether, bare MemoryBus publish baseline)."""
    data = encode(PlanRequest(request_id=1, mission=MISSION))
    emu_us, base_us = [], []
    for _ in range(repeats):
        bus, clock = MemoryBus(), SimClock()
        emu = LinkEmu(
            LinkEmuConfig(clock="sim", surfacing="never", underwater_profile="tether"),
            bus,
            clock,
            shore_bus=bus,
        )
        up_key, shore_key = bus.key(keys.UPLINK_PLAN_REQUEST), bus.key(keys.SHORE_PLAN_REQUEST)
        t0 = time.perf_counter()
        for i in range(n):
            bus.publish_raw(up_key, data)
            clock.update((i + 1) * 1_000_000)  # tether delivers in 0.54 ms
            emu.poll()
        emu_us.append((time.perf_counter() - t0) / n * 1e6)
        assert sum(1 for k, _ in bus.sent if k == shore_key) == n
        bus2 = MemoryBus()
        t0 = time.perf_counter()
        for _ in range(n):
            bus2.publish_raw(up_key, data)
            bus2.publish_raw(shore_key, data)
        base_us.append((time.perf_counter() - t0) / n * 1e6)
    return median(emu_us), median(base_us)


def sized_request(request_id: int, size_b: int) -> PlanRequest:
    """A PlanRequest whose encoding is exactly size_b bytes (or the nearest above)."""
    k = max(0, size_b - len(encode(PlanRequest(request_id=request_id, mission=""))))
    while len(encode(PlanRequest(request_id=request_id, mission="x" * k))) > size_b and k > 0:
        k -= 1
    return PlanRequest(request_id=request_id, mission="x" * k)


def zenoh_fidelity(profile: str, size_b: int, n_lone: int, n_burst: int, rounds: int = 3) -> dict[str, float]:
    """Through a real router and the service as a process (wall clock): latency and rate vs the model.

    Each round sends n_lone spaced messages (latency) then a burst of n_burst (rate); the figures are
    medians over the rounds, since the wall clock of a shared machine is noisy.
    """
    p = load_profile(profile)
    prefix = unique_prefix()
    arrivals: dict[int, float] = {}
    lock = threading.Lock()

    def on_req(m: PlanRequest) -> None:
        with lock:
            arrivals.setdefault(m.request_id, time.perf_counter())

    lo, mean, hi = p.expected_latency_s("up", size_b)
    cycle_s = (p.airtime_ns("up", size_b) + p.arq_wait_ns()) / NS
    model_rate = 8 * size_b / cycle_s
    per_round = n_lone + n_burst
    sent: dict[int, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        router = start_router()
        try:
            sp = start_service(
                "services.link_emu",
                router,
                prefix,
                Path(tmp),
                args=["--set", f'underwater_profile="{profile}"', "--set", 'surfacing="never"'],
            )
            try:
                with ZenohBus.open(bus_config(router, prefix)) as bus:
                    bus.on_message(keys.SHORE_PLAN_REQUEST, on_req)
                    time.sleep(0.5)
                    pub = bus.publisher(keys.UPLINK_PLAN_REQUEST)
                    for r in range(rounds):
                        base = r * per_round
                        for i in range(n_lone):
                            msg = sized_request(base + i, size_b)
                            sent[base + i] = time.perf_counter()
                            pub.put(msg)
                            time.sleep(hi + 0.03)
                        for msg in [sized_request(base + n_lone + i, size_b) for i in range(n_burst)]:
                            pub.put(msg)
                        time.sleep(hi + n_burst * cycle_s + 0.3)
            finally:
                sp.stop()
        finally:
            router.stop()
    # Latency: pooled over all rounds; rate: median over rounds.
    lone = [arrivals[i] - sent[i] for i in sent if i in arrivals]
    rates, mps = [], []
    for r in range(rounds):
        base = r * per_round
        # Channel rate between the burst's 10th and 90th percentile messages, by position in the
        # burst, so lost messages still count for their airtime and a late first poll does not skew it.
        got = [i for i in range(n_burst) if base + n_lone + i in arrivals]
        if len(got) < 2:
            continue
        a = next((i for i in got if i >= n_burst // 10), got[0])
        b = next((i for i in reversed(got) if i <= n_burst - n_burst // 10), got[-1])
        t_a, t_b = arrivals[base + n_lone + a], arrivals[base + n_lone + b]
        if b > a and t_b > t_a:
            rates.append(8 * size_b * (b - a) / (t_b - t_a))
            mps.append((b - a) / (t_b - t_a))
    nan = float("nan")
    return {
        # Medians and p90: a shared 2-core machine stalls a process now and then (100+ ms).
        "latency_error_ms": median([(x - mean) * 1e3 for x in lone]) if lone else nan,
        "latency_p90_excess_ms": (percentile([abs(x - mean) for x in lone], 90) - p.jitter_s / 2) * 1e3
        if lone
        else nan,
        "rate_error_pct": 100 * (median(rates) - model_rate) / model_rate if rates else nan,
        "loss_pct": 100 * (1 - len(arrivals) / (rounds * per_round)),
        "msgs_per_s": median(mps) if mps else nan,
    }


def main() -> None:
    presets = load_presets()
    figures: dict[str, tuple[float, str]] = {}
    for name, p in presets.items():
        if not p.is_up("up"):
            continue
        measured, analytic = goodput(p)
        figures[f"link_rate_configured_bps_{name}"] = (p.up_rate_bps, "bit/s")
        figures[f"link_goodput_bps_{name}"] = (measured, "bit/s")
        figures[f"link_goodput_model_bps_{name}"] = (analytic, "bit/s")
        figures[f"link_rate_error_pct_{name}"] = (100 * (measured - analytic) / analytic, "%")
        err, excess = latency_error_ms(p, min(200, p.mtu_b("up") or 200))
        figures[f"link_latency_error_ms_{name}"] = (err, "ms")
        figures[f"link_latency_excess_over_jitter_ms_{name}"] = (excess, "ms")
        meas, exp, ok = loss_figures(p)
        figures[f"link_loss_measured_pct_{name}"] = (meas, "%")
        figures[f"link_loss_expected_pct_{name}"] = (exp, "%")
        figures[f"link_loss_in_99ci_{name}"] = (float(ok), "bool")
    for name in ("surface_wifi", "acoustic_fsk80"):
        burst, burst_exp, frag_loss = ge_bursts(presets[name])
        figures[f"link_ge_burst_frames_{name}"] = (burst, "fragments")
        figures[f"link_ge_burst_expected_frames_{name}"] = (burst_exp, "fragments")
        figures[f"link_ge_fragment_loss_pct_{name}"] = (frag_loss, "%")
    frags, noarq, exp, arq = fragmentation(presets["acoustic_psk_mid"], 2048)
    figures["link_frag_count_2kB_psk_mid"] = (frags, "fragments")
    figures["link_frag_loss_noarq_pct_2kB_psk_mid"] = (noarq, "%")
    figures["link_frag_loss_noarq_expected_pct_2kB_psk_mid"] = (exp, "%")
    figures["link_frag_loss_arq_pct_2kB_psk_mid"] = (arq, "%")
    m64 = presets["acoustic_m64"]
    overlaps, up_s, down_s = half_duplex(m64)
    figures["link_half_duplex_overlaps_acoustic_m64"] = (overlaps, "count")
    figures["link_half_duplex_up_latency_s_acoustic_m64"] = (up_s, "s")
    figures["link_half_duplex_down_latency_s_acoustic_m64"] = (down_s, "s")
    bare = encode(PlanRequest(request_id=1, mission=MISSION))
    snap = encode(
        PlanRequest(
            request_id=1, mission=MISSION, snapshot=b"\xff" * 2000, snapshot_width=160, snapshot_height=120
        )
    )
    figures["link_plan_request_bytes_bare"] = (len(bare), "B")
    figures["link_plan_request_bytes_snapshot_2kB"] = (len(snap), "B")
    for name in (
        "acoustic_m64",
        "acoustic_fsk80",
        "acoustic_psk_mid",
        "acoustic_psk_high",
        "iridium_sbd",
        "surface_wifi",
    ):
        p = presets[name]
        figures[f"link_plan_request_latency_s_{name}"] = (lone_latency(p, "up", bare), "s")
        figures[f"link_plan_request_snapshot_latency_s_{name}"] = (lone_latency(p, "up", snap), "s")
    figures["link_plan_request_model_s_acoustic_m64"] = (m64.expected_latency_s("up", len(bare))[0], "s")
    figures["link_plan_request_delivered_pct_acoustic_m64"] = (delivery_pct(m64, bare), "%")
    figures["link_plan_request_snapshot_delivered_pct_acoustic_m64"] = (delivery_pct(m64, snap, 40), "%")
    iri = presets["iridium_sbd"]
    plan = encode(
        Plan(
            request_id=1,
            mission=MISSION,
            sub_tasks=(
                SubTask(
                    instruction="turn right until the far pillar is visible", done_when="far pillar centred"
                ),
                SubTask(
                    instruction="go forward keeping the middle pillar on the left",
                    done_when="middle pillar passed",
                ),
                SubTask(instruction="approach the far pillar", done_when="pillar fills the view"),
            ),
            reasoning="The middle pillar blocks the straight path.",
        )
    )
    compact = encode(
        Plan(
            request_id=1,
            mission="",
            sub_tasks=(
                SubTask(instruction="turn right to far pillar"),
                SubTask(instruction="pass middle pillar on left"),
                SubTask(instruction="approach far pillar"),
            ),
        )
    )
    figures["link_iridium_plan_bytes"] = (len(plan), "B")
    figures["link_iridium_plan_fragments"] = (len(iri.fragments("down", len(plan))), "sessions")
    figures["link_iridium_plan_latency_s"] = (lone_latency(iri, "down", plan), "s")
    figures["link_iridium_compact_plan_bytes"] = (len(compact), "B")
    figures["link_iridium_compact_plan_latency_s"] = (lone_latency(iri, "down", compact), "s")
    with tempfile.TemporaryDirectory() as tmp:
        fast = Path(tmp) / "acoustic_16k.toml"  # an acoustic-like modem fast enough to time on the wall clock
        fast.write_text(
            'base = "acoustic_psk_high"\nup_rate_bps = 16000.0\nrange_m = 150.0\npreamble_s = 0.02\n'
            'jitter_s = 0.0\nretransmit_max = 0\nqueue_limit_n = 200\n[loss]\nkind = "none"\n'
        )
        runs = {
            "tether": ("tether", 1400, 20, 600),
            "surface_wifi": ("surface_wifi", 1400, 30, 600),
            "acoustic_16k": (str(fast), 400, 6, 30),
        }
        for name, (prof, size, n_lone, n_burst) in runs.items():
            z = zenoh_fidelity(prof, size, n_lone, n_burst)
            figures[f"link_zenoh_latency_error_ms_{name}"] = (z["latency_error_ms"], "ms")
            figures[f"link_zenoh_latency_p90_excess_ms_{name}"] = (z["latency_p90_excess_ms"], "ms")
            figures[f"link_zenoh_rate_error_pct_{name}"] = (z["rate_error_pct"], "%")
            figures[f"link_zenoh_loss_measured_pct_{name}"] = (z["loss_pct"], "%")
            figures[f"link_zenoh_burst_msgs_per_s_{name}"] = (z["msgs_per_s"], "messages/s")
    figures["link_bench_loadavg_1min"] = (os.getloadavg()[0], "load")  # wall-clock figures depend on it
    emu_us, base_us = overhead_us_tether()
    figures["link_overhead_us_tether"] = (emu_us - base_us, "us/message")
    figures["link_service_us_per_message_tether"] = (emu_us, "us/message")
    figures["link_bare_publish_us_per_message"] = (base_us, "us/message")
    record(figures)


if __name__ == "__main__":
    main()
