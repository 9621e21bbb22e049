"""Plans that fit the acoustic link: sizes, delivery times in sim time, and success submerged only.

- plan_compact_bytes_<scenario> / plan_full_bytes_<scenario>: for every library mission, the plan
  the gateway sends over a narrow link (typed sub-tasks, no snapshot: what a submerged vehicle
  asks with) and over a wide one (prose and chain-of-thought, from the first view's snapshot);
  the embedded cloud brain over its HTTP API (WSGI transport), the gateway's own form choice.
- plan_delivery_s_<profile>, plan_delivered_pct_<profile>: the case study's compact plan through
  the link emulator's shaper with the profile as it is (loss, ARQ, jitter), one lone message per
  seed, sim time: median over the seeds it was delivered in, and how often it was (the vehicle
  asks again for a lost one); plan_full_delivery_s_<profile>: the full plan, lossless, for scale.
- plan_request_*_bytes and _frames_<profile>: the compact request by digest (what a vehicle sends
  once the shore has the mission), with the mission text, and the full request with its snapshot.
- telemetry_*_bytes, telemetry_compact_frames_<profile>, telemetry_compact_channel_pct_<profile>:
  the compact report and the share of the modem's time it takes at its period.
- success_windows_library, success_submerged_<profile>_library: the success table's library tasks
  (services/mission/benchmark.py TASKS; the scenario's own water and seed, one episode each,
  in-process, DBM) with the scenario's surface window, and with no window at all (only the acoustic
  link from t=0: the plan is asked for and delivered submerged). `uvla bench success --fixed --link
  submerged:<profile>` runs the same cells with more episodes.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
from typing import Any

import cv2
import httpx

from bench.common import median, record
from services.brain_gateway.service import BrainGateway, BrainGatewayConfig
from services.camera.render import RenderParams, render_view
from services.cerebellum.config import CerebellumConfig
from services.heuristic_vlm.app import App
from services.link_emu.profiles import load_profile
from services.link_emu.shaper import NS, LinkShaper
from services.mission.benchmark import TASKS
from services.mission.inprocess import run_composed
from services.mission.runner import MissionOptions, overrides
from shared import keys
from shared.bus import MemoryBus
from shared.clock import WallClock
from shared.messages import LinkState, PlanRequest, PlanRequestCompact, Telemetry, TelemetryCompact
from shared.plan_text import mission_digest
from shared.scenario import builtin_scenarios, load_scenario
from shared.vlm.brains import Planner
from shared.vlm.client import VlmClient
from shared.vlm.config import VlmConfig
from shared.wire import encode

ACOUSTIC = ("acoustic_fsk80", "acoustic_m64", "acoustic_psk_mid")
SEEDS = 400
STAMP_NS = 3_600 * NS  # an hour into a mission: stamps at their full size on the wire


def link_state(profile: str) -> LinkState:
    p = load_profile(profile)
    return LinkState(profile=p.name, wide=p.wide, up=p.budget("up"), down=p.budget("down"))


def first_view(scenario: str) -> bytes:
    sc = load_scenario(scenario)
    img = render_view(
        sc, sc.start.position_m, (0.0, 0.0, sc.start.yaw_rad), RenderParams(width=160, height=120)
    )
    return bytes(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 40])[1].tobytes())


def plans() -> dict[str, tuple[bytes, bytes]]:
    """scenario -> (compact plan bytes over acoustic_fsk80, full plan bytes over surface_wifi)."""
    bus = MemoryBus()
    cfg = BrainGatewayConfig(vlm=VlmConfig(base_url="http://embedded.invalid/v1", retries=0))
    client = VlmClient(cfg.vlm, transport=httpx.WSGITransport(app=App()), env={})
    gw = BrainGateway(cfg, bus, WallClock(), planner=Planner(client))
    out: dict[str, tuple[bytes, bytes]] = {}
    try:
        for i, name in enumerate(builtin_scenarios()):
            mission = load_scenario(name).mission
            got = []
            for j, (profile, snapshot) in enumerate(
                (("acoustic_fsk80", b""), ("surface_wifi", first_view(name)))
            ):
                bus.publish(keys.SHORE_LINK_STATE, link_state(profile))
                bus.sent.clear()
                bus.publish(
                    keys.SHORE_PLAN_REQUEST,
                    PlanRequest(
                        stamp_ns=STAMP_NS, request_id=2 * i + j + 1, mission=mission, snapshot=snapshot
                    ),
                )
                gw.poll()
                down = {bus.key(keys.SHORE_PLAN), bus.key(keys.SHORE_PLAN_COMPACT)}
                (data,) = [d for k, d in bus.sent if k in down]
                got.append(data)
            out[name] = (got[0], got[1])
    finally:
        gw.close()
        client.close()
    return out


def delivery(profile: str, data: bytes) -> tuple[float, float]:
    """(median delivery s over the seeds it arrived in, % of seeds it arrived in) for a lone message down."""
    p = load_profile(profile)
    times = []
    for seed in range(SEEDS):
        sh = LinkShaper(p, seed)
        sh.offer("down", "plan", data, 0, priority=0)
        times += [d.latency_s for d in sh.run_until_idle()]
    return (median(times) if times else float("nan")), 100.0 * len(times) / SEEDS


def lossless_s(profile: str, size_b: int) -> float:
    return load_profile(profile).expected_latency_s("down", size_b)[1]


def _episode(job: tuple[str, str]) -> tuple[str, str, dict[str, Any]]:
    scenario, profile = job
    sc = load_scenario(scenario)
    opts = MissionOptions(
        text=sc.mission, scenario=scenario, link=profile, surfacing="never" if profile else ""
    )
    try:
        row = run_composed(opts, overrides(opts))
    except Exception as e:  # an episode that errors is reported as such, never skipped
        row = {"outcome": "error", "reason": f"{type(e).__name__}: {e}"[:200]}
    return scenario, profile, row


def success(profiles: tuple[str, ...]) -> dict[tuple[str, str], dict[str, Any]]:
    jobs = [(s, p) for s in TASKS.values() for p in ("", *profiles)]
    workers = max(1, min(len(jobs), os.cpu_count() or 1))
    with mp.get_context("spawn").Pool(workers) as pool:
        return {(s, p): row for s, p, row in pool.imap_unordered(_episode, jobs)}


def main() -> None:
    figures: dict[str, tuple[float, str]] = {}
    made = plans()
    for name, (compact, full) in made.items():
        figures[f"plan_compact_bytes_{name}"] = (len(compact), "B")
        figures[f"plan_full_bytes_{name}"] = (len(full), "B")
    case, case_full = made["case_study"]
    for profile in ACOUSTIC:
        t, pct = delivery(profile, case)
        figures[f"plan_delivery_s_{profile}"] = (t, "s")
        figures[f"plan_delivered_pct_{profile}"] = (pct, "%")
        figures[f"plan_full_delivery_s_{profile}"] = (lossless_s(profile, len(case_full)), "s")
        figures[f"plan_compact_frames_{profile}"] = (
            load_profile(profile).budget("down").frames(len(case)),
            "frames",
        )
    mission = load_scenario("case_study").mission
    by_digest = encode(
        PlanRequestCompact(
            stamp_ns=STAMP_NS,
            request_id=200,
            mission_digest=mission_digest(mission),
            reason="sub_task_budget",
            steps=119,
            sub_tasks_done=2,
        )
    )
    with_text = encode(
        PlanRequestCompact(
            stamp_ns=STAMP_NS, request_id=1, mission_digest=mission_digest(mission), mission=mission
        )
    )
    full_req = encode(
        PlanRequest(
            stamp_ns=STAMP_NS,
            request_id=1,
            mission=mission,
            snapshot=first_view("case_study"),
            snapshot_width=160,
            snapshot_height=120,
            progress="0 steps",
        )
    )
    figures["plan_request_compact_bytes"] = (len(by_digest), "B")
    figures["plan_request_compact_with_text_bytes"] = (len(with_text), "B")
    figures["plan_request_full_bytes"] = (len(full_req), "B")
    tel = encode(
        TelemetryCompact(
            stamp_ns=STAMP_NS,
            position_ned_dm=(-254, 312, 47),
            yaw_deg=-171,
            step=119,
            sub_task_index=2,
            phase="executing",
            run="running",
            fallbacks=3,
        )
    )
    tel_full = encode(
        Telemetry(
            stamp_ns=STAMP_NS,
            position_ned_m=(-25.43, 31.21, 4.71),
            yaw_rad=-2.98,
            step=119,
            sub_task_index=2,
            status="executing/running",
        )
    )
    figures["telemetry_compact_bytes"] = (len(tel), "B")
    figures["telemetry_full_bytes"] = (len(tel_full), "B")
    period_s = CerebellumConfig().telemetry_compact_period_s
    for profile in ACOUSTIC:
        up = load_profile(profile).budget("up")
        figures[f"plan_request_compact_frames_{profile}"] = (up.frames(len(by_digest)), "frames")
        figures[f"plan_request_full_frames_{profile}"] = (up.frames(len(full_req)), "frames")
        figures[f"plan_request_compact_delivery_s_{profile}"] = (up.delivery_s(len(by_digest)), "s")
        figures[f"telemetry_compact_frames_{profile}"] = (up.frames(len(tel)), "frames")
        busy_s = up.delivery_s(len(tel)) - up.one_way_s - up.jitter_s / 2  # the modem's own time for it
        figures[f"telemetry_compact_channel_pct_{profile}"] = (100.0 * busy_s / period_s, "%")
    if "--no-success" not in sys.argv:
        rows = success(("acoustic_psk_mid", "acoustic_fsk80"))
        print(f"  {'scenario':22s} {'link':18s} outcome   sim_s  link_B  reason")
        for (s, p), row in sorted(rows.items()):
            print(
                f"  {s:22s} {p or 'windows':18s} {row['outcome']:8s} {row.get('sim_s', 0):6.1f} "
                f"{row.get('link_bytes', 0):6d}  {row['reason'][:60]}"
            )
        for p in ("", "acoustic_psk_mid", "acoustic_fsk80"):
            won = sum(1 for (_, q), row in rows.items() if q == p and row["outcome"] == "success")
            name = "success_windows_library" if not p else f"success_submerged_{p}_library"
            figures[name] = (won, "episodes")
        figures["success_library_episodes"] = (len(TASKS), "episodes")
    record(figures)


if __name__ == "__main__":
    main()
