"""Cerebellum and brain gateway as real processes over a real Zenoh router, with a real HTTP model.

The test plays the simulator, camera, MPC and the link (tests/cerebellum/vehicle_peer.py).
"""

from __future__ import annotations

import json
import signal
from pathlib import Path

import pytest

from shared import keys
from shared.bus import ZenohBus
from shared.messages import Mission, MissionStatus
from tests.cerebellum.chat_server import ChatServer, decision_json, plan_json
from tests.cerebellum.vehicle_peer import VehiclePeer
from tests.support import Router, bus_config, free_port, metric_value, start_service

pytestmark = pytest.mark.integration

MISSION = Mission(mission_id=1, text="go to the farthest pillar and avoid the middle one")
FAST = [
    "--set",
    "think_latency_s=0.05",
    "--set",
    "frame_wait_s=0.5",
    "--set",
    "snapshot_wait_s=0.5",
    "--set",
    "frame_decimation_steps=5",
]


def vlm_args(url: str, retries: int = 0) -> list[str]:
    return ["--set", f"vlm.base_url={url}", "--set", f"vlm.retries={retries}", "--set", "vlm.timeout_s=5.0"]


def test_dual_brain_over_the_bus(router: Router, prefix: str, tmp_path: Path) -> None:
    """gateway + cerebellum: plan over the (test's) link, steps in lockstep, contextual closure."""
    answers = iter(
        [decision_json("left", "medium", reasoning="pillar to the left")] * 2
        + [decision_json("hold", sub_task_done=True, reasoning="facing it")]
        + [decision_json("forward", mission_done=True, reasoning="arrived")] * 50
    )

    def answer(role: str, body: dict[str, object]) -> str:
        return plan_json("turn to the far pillar", "go to it") if role == "plan" else next(answers)

    with ChatServer(answer) as server:
        gw = start_service("services.brain_gateway", router, prefix, tmp_path, args=vlm_args(server.base_url))
        cb = start_service(
            "services.cerebellum", router, prefix, tmp_path, args=[*vlm_args(server.base_url), *FAST]
        )
        try:
            with ZenohBus.open(bus_config(router, prefix)) as bus:
                peer = VehiclePeer(bus)
                peer.run_until(lambda p: False, 0.3)  # let subscriptions settle
                bus.publish(keys.MISSION, MISSION)
                ok = peer.run_until(lambda p: any(d.mission_done for d in p.decisions), 30.0)
                assert ok, cb.log()[-3000:]
            assert len(peer.requests) == 1 and peer.requests[0].snapshot_width == 160
            assert len(peer.plans) == 1 and peer.plans[0].ok and len(peer.plans[0].sub_tasks) == 2
            ds = peer.decisions
            assert [d.decision for d in ds] == ["left", "left", "hold", "forward"]
            assert [d.sub_task_index for d in ds] == [0, 0, 0, 1]
            assert all(d.frame_seq >= 0 and d.cmd_id >= 0 and d.latency_ms > 0 and d.reasoning for d in ds)
            assert {d.cmd_id for d in ds} <= {c.cmd_id for c in peer.cmds}
            text = cb.metrics()
            assert metric_value(text, "uvla_cerebellum_decisions_total", decision="left") == 2
            assert metric_value(text, "uvla_cerebellum_missions_total", outcome="success") == 1
            assert metric_value(gw.metrics(), "uvla_brain_gateway_plans_total", outcome="ok") == 1
            assert '"mission ended"' in cb.log() and '"status": "success"' in cb.log()
        finally:
            assert cb.stop() == 0
            assert gw.stop() == 0


def test_garbage_model_gives_counted_fallbacks(router: Router, prefix: str, tmp_path: Path) -> None:
    with ChatServer(lambda role, body: "the pillar is over there, probably") as server:
        cb = start_service(
            "services.cerebellum",
            router,
            prefix,
            tmp_path,
            args=[
                *vlm_args(server.base_url),
                *FAST,
                "--set",
                "rules.mode=sbm",
                "--set",
                "rules.max_consecutive_fallbacks=3",
            ],
        )
        try:
            with ZenohBus.open(bus_config(router, prefix)) as bus:
                peer = VehiclePeer(bus)
                peer.run_until(lambda p: False, 0.3)
                bus.publish(keys.MISSION, MISSION)
                assert peer.run_until(lambda p: len(p.decisions) >= 3, 30.0), cb.log()[-3000:]
                peer.run_until(lambda p: False, 0.5)
                bus.publish_raw(bus.key(keys.MISSION), b"\x93not a mission")  # undecodable: counted, dropped
                bus.publish_raw(bus.key(keys.DOWNLINK_PLAN), b"")
                peer.run_until(lambda p: False, 0.5)
            assert all(d.fallback and d.decision == "hold" for d in peer.decisions)
            assert {c.direction for c in peer.cmds} == {"hold"}
            text = cb.metrics()
            assert metric_value(text, "uvla_cerebellum_fallbacks_total", reason="bad_reply_no_json") == 3
            assert metric_value(text, "uvla_cerebellum_missions_total", outcome="failure") == 1
            assert metric_value(text, "uvla_messages_rejected_total") >= 2
            assert cb.proc.poll() is None  # still running, holding
        finally:
            assert cb.stop() == 0


def test_a_dead_planner_is_asked_again_then_ends_the_mission_with_its_endpoint(
    router: Router, prefix: str, tmp_path: Path
) -> None:
    url = f"http://127.0.0.1:{free_port()}/v1"
    cb = start_service(
        "services.cerebellum",
        router,
        prefix,
        tmp_path,
        args=[*vlm_args(url), *FAST, "--set", "brain_outage_abort_s=2.0", "--set", "brain_retry_s=0.3"],
    )
    gw = start_service("services.brain_gateway", router, prefix, tmp_path, args=vlm_args(url))
    try:
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            statuses = bus.subscribe(keys.MISSION_STATUS)
            peer = VehiclePeer(bus)
            seen: list[MissionStatus] = []

            def ended(p: VehiclePeer) -> bool:
                seen.extend(statuses.drain())
                return any(s.status == "failure" for s in seen)

            peer.run_until(lambda p: False, 0.3)
            bus.publish(keys.MISSION, MISSION)
            assert peer.run_until(ended, 30.0), cb.log()[-3000:]
        # The gateway said the planner failed (not a refusal); the cerebellum asked again, holding, then gave up.
        assert len(peer.plans) >= 2 and all(not p.ok and p.failed and url in p.refusal for p in peer.plans)
        assert peer.decisions == [] and {c.direction for c in peer.cmds} == {"hold"}
        end = next(s for s in seen if s.status == "failure")
        assert (
            end.reason.startswith("planner model unreachable for 2 s")
            and f"no connection to {url}" in end.reason
        )
        assert metric_value(gw.metrics(), "uvla_brain_gateway_plans_total", outcome="error_connect") >= 2
        logs = [json.loads(line) for line in cb.log().splitlines() if line.startswith("{")]
        assert any(rec.get("msg") == "mission ended" and rec.get("status") == "failure" for rec in logs)
    finally:
        assert cb.stop() == 0
        assert gw.stop() == 0


def test_a_killed_cerebellum_resumes_its_mission_from_its_state_file(
    router: Router, prefix: str, tmp_path: Path
) -> None:
    """SIGKILL mid-mission, a new process with the same config: same plan, same sub-task, step numbers go on."""

    def answer(role: str, body: dict[str, object]) -> str:
        return (
            plan_json("turn to the far pillar", "go to it")
            if role == "plan"
            else decision_json("left", "low")
        )

    state = ["--set", f'state_dir="{tmp_path / "state"}"']
    with ChatServer(answer) as server:
        gw = start_service("services.brain_gateway", router, prefix, tmp_path, args=vlm_args(server.base_url))
        args = [*vlm_args(server.base_url), *FAST, *state]
        cb = start_service("services.cerebellum", router, prefix, tmp_path, args=args)
        try:
            with ZenohBus.open(bus_config(router, prefix)) as bus:
                peer = VehiclePeer(bus)
                peer.run_until(lambda p: False, 0.3)
                bus.publish(keys.MISSION, MISSION)
                assert peer.run_until(lambda p: len(p.decisions) >= 3, 30.0), cb.log()[-3000:]
                cb.proc.send_signal(signal.SIGKILL)
                cb.proc.wait(10)
                cb.close_log()
                before = len(peer.decisions)
                n_requests = len(peer.requests)
                cb = start_service("services.cerebellum", router, prefix, tmp_path, args=args)
                assert peer.run_until(lambda p: len(p.decisions) >= before + 2, 30.0), cb.log()[-3000:]
            steps = [d.step for d in peer.decisions]
            # The state is saved before each decision goes out: numbers go on, none twice (a kill between
            # the save and the publish would cost that one record: at most one gap).
            assert all(b > a for a, b in zip(steps, steps[1:], strict=False)), steps
            assert steps[before] - steps[before - 1] in (1, 2) and steps[-1] - len(steps) <= 1, steps
            after = peer.decisions[before:]
            assert all(d.sub_task == "turn to the far pillar" and d.sub_task_index == 0 for d in after)
            assert len(peer.requests) == n_requests  # the plan came from the file, not over the link
            assert len({c.cmd_id for c in peer.cmds}) == len(peer.cmds)  # no command id reused
            assert '"mission resumed"' in cb.log()
        finally:
            cb.stop()
            assert gw.stop() == 0
