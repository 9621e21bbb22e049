"""Foxglove-native recordings: the recorder (on an in-memory bus) writes the Foxglove channels, and
every message of the file is valid against the schema the file declares for it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from services.recorder.mcap_log import read_recording
from shared import transforms
from shared.config import ConfigError, build
from shared.foxglove_view import FoxgloveTopics, FoxgloveViewConfig, LogClock, body_wrench_flu
from shared.messages import Mission, NavState, SimClock
from shared.motion import TRANSLATION_MPS
from shared.scenario import load_scenario
from shared.vehicle import load_vehicle
from tests.recorder.mcap_check import STEP_NS, Published, check_mcap, stamp_ns

T = FoxgloveTopics.of("auv0")


def test_every_message_is_valid_against_its_schema(recording: tuple[Path, Published]) -> None:
    path, pub = recording
    c = check_mcap(path)
    assert c.schemas[T.tf] == "foxglove.FrameTransforms"
    assert c.schemas[T.pose] == "foxglove.PoseInFrame"
    assert c.schemas[T.trail] == "foxglove.PosesInFrame"
    assert c.schemas[T.scene] == "foxglove.SceneUpdate"
    assert c.schemas[T.log] == "foxglove.Log"
    assert c.schemas[T.raw_image] == c.schemas[T.enhanced_image] == "foxglove.CompressedImage"
    assert c.schemas[T.raw_calibration] == "foxglove.CameraCalibration"
    assert c.schemas[T.control] == "uvla.ControlReference" and c.schemas[T.thrust] == "uvla.Wrench"
    assert c.schemas["/uvla/auv0/nav/state"] == "uvla.NavState"  # the project's own channels stay
    assert c.counts[T.tf] == c.counts[T.pose] == c.counts["/uvla/auv0/nav/state"] == len(pub.nav)
    assert c.counts[T.raw_image] == len(pub.raw) and c.counts[T.enhanced_image] == len(pub.enhanced)
    assert c.counts[T.thrust] == len(pub.thrust)
    # The trail every 0.5 s of sim time, the scene every 5 s (3 s of mission: once, then on the end).
    assert c.counts[T.trail] == math.ceil(len(pub.nav) * STEP_NS / 0.5e9)
    assert 1 <= c.counts[T.scene] <= 2


def test_log_time_is_sim_time(recording: tuple[Path, Published]) -> None:
    path, pub = recording
    c = check_mcap(path)
    nav_log = [log for log, _pub, _m in c.messages["/uvla/auv0/nav/state"]]
    assert nav_log == [n.stamp_ns for n in pub.nav]
    end = pub.nav[-1].stamp_ns
    for topic, items in c.messages.items():
        for log, _publish, msg in items:
            assert 0 <= log <= end + STEP_NS, topic  # the plan stamped on a wall clock too
            if hasattr(msg, "timestamp") and msg.HasField("timestamp"):
                assert stamp_ns(msg.timestamp) == log, topic
    # The plan's publish time stays its own (wall) stamp; its log time is the sim time it arrived at.
    ((plan_log, plan_pub, _),) = c.messages["/uvla/auv0/downlink/plan"]
    assert plan_log == 0 and plan_pub == 1_700_000_000_000_000_000


def test_transform_tree_pose_and_stable_frame_ids(recording: tuple[Path, Published]) -> None:
    path, pub = recording
    c = check_mcap(path)
    k = 100
    _, _, tfs = c.messages[T.tf][k]
    edges = {(t.parent_frame_id, t.child_frame_id): t for t in tfs.transforms}
    assert set(edges) == {("world", "auv0/base_link"), ("auv0/base_link", "auv0/camera")}
    position, q = transforms.body_pose(pub.nav[k].position_ned_m, pub.nav[k].euler_rad)
    body = edges[("world", "auv0/base_link")]
    assert (body.translation.x, body.translation.y, body.translation.z) == pytest.approx(position)
    assert (body.rotation.x, body.rotation.y, body.rotation.z, body.rotation.w) == pytest.approx(q)
    _, _, pose = c.messages[T.pose][k]
    assert pose.frame_id == "world" and pose.pose.position.x == pytest.approx(position[0])
    _, _, trail = c.messages[T.trail][-1]
    assert trail.frame_id == "world" and 10 < len(trail.poses) <= len(pub.nav)
    ids = {
        m.frame_id
        for topic in (T.raw_image, T.enhanced_image, T.raw_calibration)
        for _, _, m in c.messages[topic]
    }
    assert ids == {"auv0/camera"}
    _, _, img = c.messages[T.raw_image][3]
    assert img.data == pub.raw[3].data and img.format == "jpeg"
    _, _, cal = c.messages[T.raw_calibration][0]
    assert cal.width == 32 and cal.K[0] == pytest.approx(16 / math.tan(math.radians(40)))


def test_scene_draws_the_tank_every_object_and_the_goal(recording: tuple[Path, Published]) -> None:
    path, _ = recording
    sc = load_scenario("case_study")
    _, _, scene = check_mcap(path).messages[T.scene][0]
    ids = {e.id for e in scene.entities}
    assert ids == {"tank", "goal"} | {f"object/{o.id}" for o in sc.objects}
    assert all(e.frame_id == "world" for e in scene.entities)
    goal = sc.object(sc.success.goal)
    (ring,) = next(e for e in scene.entities if e.id == "goal").lines
    r = goal.radius_m + sc.success.goal_radius_m
    gx, gy, _ = transforms.ned_to_enu((*goal.position_m, 0.0))
    assert all(math.hypot(p.x - gx, p.y - gy) == pytest.approx(r) for p in ring.points)
    pillar = next(e for e in scene.entities if e.id == f"object/{sc.objects[0].id}")
    assert pillar.cylinders[0].size.x == pytest.approx(2 * sc.objects[0].radius_m)


def test_log_carries_decisions_sub_task_changes_and_reasoning(recording: tuple[Path, Published]) -> None:
    path, pub = recording
    logs = [(m.name, m.message) for _, _, m in check_mcap(path).messages[T.log]]
    decisions = [text for who, text in logs if who == "cerebellum"]
    assert len(decisions) == len(pub.decisions)
    assert all(
        f"reasoning of step {d.step}" in text for d, text in zip(pub.decisions, decisions, strict=True)
    )
    sub = [text for who, text in logs if who == "cerebellum/sub_task"]
    assert sub == [
        "now on sub-task 0: turn to the far pillar",
        "sub-task 0 done: turn to the far pillar - reasoning of step 1",
        "now on sub-task 1: approach it",
    ]
    assert any(who == "cloud_brain" and "the far pillar is the goal" in text for who, text in logs)
    assert any(who == "mission" for who, _ in logs) and any(
        who == "sim" and "success" in text for who, text in logs
    )


def test_thrust_and_velocity_references_are_plottable(recording: tuple[Path, Published]) -> None:
    path, pub = recording
    c = check_mcap(path)
    b = load_vehicle("bluerov2_heavy").allocation_matrix()
    _, _, w = c.messages[T.thrust][7]
    tau = b @ np.array(pub.thrust[7].forces_n)
    assert (w["force"]["x"], w["force"]["y"], w["force"]["z"]) == pytest.approx((tau[0], -tau[1], -tau[2]))
    assert w["torque"]["z"] == pytest.approx(-tau[5]) and w["frame_id"] == "auv0/base_link"
    refs = [m for _, _, m in c.messages[T.control]]
    # cmd 0 starts at t=0: the trapezoid of "forward medium" (0.2 s ramp, cruise to 0.5 s, down to 1 s).
    at = {round(m["profile_t_s"], 2): m for m in refs if m["cmd_id"] == 0}
    assert at[0.1]["surge_ref_mps"] == pytest.approx(0.5 * TRANSLATION_MPS["medium"])
    assert at[0.3]["surge_ref_mps"] == pytest.approx(TRANSLATION_MPS["medium"])
    assert at[0.8]["surge_ref_mps"] == pytest.approx(0.4 * TRANSLATION_MPS["medium"])
    assert at[0.3]["yaw_rate_ref_radps"] == 0.0 and at[0.3]["surge_mps"] == pytest.approx(0.3)


def test_the_report_reader_decodes_the_foxglove_images(recording: tuple[Path, Published]) -> None:
    from services.mission.report import collect

    path, pub = recording
    d = collect(read_recording(path))
    assert sorted(d.raw_frames) == [f.seq for f in pub.raw]
    assert d.raw_frames[2] == pub.raw[2].data and d.enhanced_frames[2] == pub.enhanced[2].data


def test_log_clock() -> None:
    sim = LogClock("sim")
    assert sim.log_ns(Mission(mission_id=1, text="x"), wall_ns=10**18) == 0
    assert sim.log_ns(SimClock(stamp_ns=5 * STEP_NS, step=5), wall_ns=10**18) == 5 * STEP_NS
    n = NavState(
        stamp_ns=4 * STEP_NS,
        seq=4,
        position_ned_m=(0, 0, 0),
        euler_rad=(0, 0, 0),
        velocity_body_mps=(0, 0, 0),
        angular_velocity_body_radps=(0, 0, 0),
        depth_m=0.0,
    )
    assert sim.log_ns(n, wall_ns=10**18) == 4 * STEP_NS  # a late frame keeps its own sim stamp
    wall = Mission(stamp_ns=1_700_000_000_000_000_000, mission_id=1, text="x")
    assert sim.log_ns(wall, wall_ns=10**18) == 5 * STEP_NS
    assert LogClock("wall").log_ns(n, wall_ns=123) == 123


def test_wrench_and_config_validation() -> None:
    force, torque = body_wrench_flu([[1, 1], [0, 0], [0, 0], [0, 0], [0, 0], [0.5, -0.5]], [2.0, 1.0])
    assert force == (3.0, 0.0, 0.0) and torque == (0.0, 0.0, -0.5)
    with pytest.raises(ConfigError, match="sonar_position_m"):
        build(FoxgloveViewConfig, {"mounts": {"sonar_position_m": [1.0, 2.0]}})
    cfg = build(FoxgloveViewConfig, {"mounts": {"sonar_position_m": [0.3, 0.0, 0.1]}})
    assert [m.frame for m in cfg.mounts.mounts("auv0")] == ["auv0/camera", "auv0/sonar"]
