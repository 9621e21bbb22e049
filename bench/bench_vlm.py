"""VLM client + embedded rule-based model: latency of a decision and a plan through the HTTP API.

The server runs in this process on a real loopback socket (HttpServer, threaded), the client is
the brains' VlmClient; frames are case-study views from the camera renderer at 320x240.
Figures: heuristic_decision_ms_p50 / vlm_roundtrip_ms_p50 (one executor decision, end to end),
heuristic_plan_ms_p50, vlm_client_overhead_ms_p50 (client wall time minus the server's reported
processing time), vlm_stream_decision_ms_p50 (the same over SSE), parse_decision_us_p50,
policy_decide_ms_p50 (the policy alone on a decoded frame), plan_message_bytes (the case-study
plan as a wire-encoded Plan message, what crosses the link).
"""

from __future__ import annotations

import json
import math
import time

import cv2
import numpy as np

from bench.common import median, record
from services.camera.render import Renderer, RenderParams
from services.heuristic_vlm.app import App
from services.heuristic_vlm.policy import PolicyParams, decide, read_prompt
from services.heuristic_vlm.service import HttpServer
from shared.messages import Plan
from shared.scenario import load_scenario
from shared.vlm.brains import Executor, Planner
from shared.vlm.client import VlmClient
from shared.vlm.config import VlmConfig
from shared.vlm.replies import parse_decision
from shared.wire import encode

N_DECISIONS = 60
N_PLANS = 30


def main() -> None:
    sc = load_scenario("case_study")
    rend = Renderer(sc, RenderParams(width=320, height=240))
    frames = []
    for i in range(6):
        img = rend.render((0.3 * i, 0.1 * i, 1.5), (0.0, 0.0, math.radians(8.0 * i)), i)
        frames.append(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes())
    server = HttpServer(App(), "127.0.0.1", 0)
    try:
        figures: dict[str, tuple[float, str]] = {}
        for stream in ("off", "on"):
            with VlmClient(VlmConfig(base_url=server.base_url, stream=stream), env={}) as client:
                ex = Executor(client)
                walls, overheads = [], []
                for i in range(N_DECISIONS + 5):
                    t0 = time.perf_counter()
                    _, res = ex.decide(sc.mission, None, 0, [], [], "depth 1.50 m", frames[i % len(frames)])
                    wall = time.perf_counter() - t0
                    if i >= 5:  # warm-up: connection set-up, first imports
                        walls.append(wall * 1000.0)
                        overheads.append((res.latency_s - res.server_s) * 1000.0)
                if stream == "off":
                    figures["heuristic_decision_ms_p50"] = (median(walls), "ms")
                    figures["vlm_roundtrip_ms_p50"] = (median(walls), "ms")
                    figures["vlm_client_overhead_ms_p50"] = (median(overheads), "ms")
                else:
                    figures["vlm_stream_decision_ms_p50"] = (median(walls), "ms")
                if stream == "off":
                    planner = Planner(client)
                    plan_ms = []
                    for i in range(N_PLANS + 3):
                        t0 = time.perf_counter()
                        plan, res = planner.plan(sc.mission, frames[0], "")
                        if i >= 3:
                            plan_ms.append((time.perf_counter() - t0) * 1000.0)
                    figures["heuristic_plan_ms_p50"] = (median(plan_ms), "ms")
                    msg = Plan(
                        request_id=1,
                        mission=sc.mission,
                        sub_tasks=plan.sub_tasks,
                        reasoning=plan.reasoning,
                        model=res.model,
                        ok=True,
                    )
                    figures["plan_message_bytes"] = (float(len(encode(msg))), "bytes")
        # The pieces alone: the policy on a decoded frame, and parsing a reply.
        ex_prompt = Executor(None)  # type: ignore[arg-type]
        user = ex_prompt.user_prompt(sc.mission, None, 0, [], [], "depth 1.50 m")
        view = read_prompt(ex_prompt.system_template.render(), user)
        decoded = [cv2.imdecode(np.frombuffer(f, np.uint8), cv2.IMREAD_COLOR) for f in frames]
        params = PolicyParams()
        pol = []
        for i in range(60):
            t0 = time.perf_counter()
            r = decide(view, decoded[i % len(decoded)], params)
            pol.append((time.perf_counter() - t0) * 1000.0)
        figures["policy_decide_ms_p50"] = (median(pol), "ms")
        text = (
            "Here is my decision:\n```json\n"
            + json.dumps(
                {
                    "reasoning": r.reasoning,
                    "decision": r.decision,
                    "velocity": r.velocity,
                    "sub_task_done": False,
                    "mission_done": False,
                }
            )
            + "\n```"
        )
        parse = []
        for _ in range(500):
            t0 = time.perf_counter()
            parse_decision(text)
            parse.append((time.perf_counter() - t0) * 1e6)
        figures["parse_decision_us_p50"] = (median(parse), "us")
        record(figures)
    finally:
        server.close()


if __name__ == "__main__":
    main()
