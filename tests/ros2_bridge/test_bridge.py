"""The ROS 2 bridge as a real process between the real simulator (on Zenoh) and a ROS 2 listener in
a separate process (Cyclone DDS, the same CDR types): values against the simulator's, and a
mission from ROS 2 reaching the bus."""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from services.ros2_bridge import topics as rt
from shared import keys, transforms
from shared.bus import ZenohBus
from shared.messages import CameraFrame, Decision, EnhancedFrame, NavState, ThrusterCmd
from shared.vehicle import load_vehicle
from tests.recorder.mcap_check import jpeg
from tests.support import REPO, Router, bus_config, metric_value, start_service

pytestmark = pytest.mark.integration

# DDS on loopback only, unicast discovery: the test reaches no other host and no other test's domain.
LOOPBACK = (
    '<CycloneDDS><Domain id="any"><General><Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces>'
    "<AllowMulticast>false</AllowMulticast></General><Discovery><ParticipantIndex>auto</ParticipantIndex>"
    '<MaxAutoParticipantIndex>20</MaxAutoParticipantIndex><Peers><Peer address="127.0.0.1"/></Peers>'
    "</Discovery></Domain></CycloneDDS>"
)
FORCES = (1.0, -1.0, 2.0, 0.5, 0.0, 0.0, 0.0, 0.0)


def feed(stop: threading.Event, router: Router, prefix: str, raw: bytes, enhanced: bytes) -> None:
    """What the rest of the stack would publish beside the simulator: frames, thrust, decisions."""
    with ZenohBus.open(bus_config(router, prefix)) as bus:
        k = 0
        while not stop.is_set():
            bus.publish(keys.CAMERA_RAW, CameraFrame(stamp_ns=k, seq=k, width=32, height=24, data=raw))
            bus.publish(
                keys.CAMERA_ENHANCED, EnhancedFrame(stamp_ns=k, seq=k, width=32, height=24, data=enhanced)
            )
            bus.publish(keys.THRUSTERS_CMD, ThrusterCmd(stamp_ns=k, forces_n=FORCES, source="test"))
            bus.publish(
                keys.DECISION, Decision(stamp_ns=k, step=k, reasoning=f"because {k}", decision="left")
            )
            k += 1
            stop.wait(0.1)


def test_ros2_listener_sees_the_simulator_and_can_send_a_mission(
    router: Router, prefix: str, tmp_path: Path
) -> None:
    domain = random.randint(100, 230)
    env = {"CYCLONEDDS_URI": LOOPBACK}
    navs: dict[int, NavState] = {}
    sim = start_service("services.sim", router, prefix, tmp_path, args=["--set", 'mode="realtime"'])
    bridge = start_service(
        "services.ros2_bridge", router, prefix, tmp_path, env=env, args=["--set", f"domain_id={domain}"]
    )
    raw, enhanced = jpeg(40), jpeg(200)
    stop = threading.Event()
    with ZenohBus.open(bus_config(router, prefix)) as bus:
        bus.on_message(keys.NAV_STATE, lambda n: navs.__setitem__(n.stamp_ns, n))
        missions = bus.subscribe(keys.MISSION)
        pub = threading.Thread(target=feed, args=(stop, router, prefix, raw, enhanced), daemon=True)
        pub.start()
        try:
            reader = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "tests.ros2_bridge.dds_reader",
                    str(domain),
                    "auv0",
                    "40",
                    "survey the pillars",
                ],
                cwd=REPO,
                env={**os.environ, **env},
                capture_output=True,
                text=True,
                timeout=90,
            )
            assert reader.returncode == 0, reader.stderr[-3000:]
            deadline = time.monotonic() + 10
            mission = None
            while mission is None and time.monotonic() < deadline:
                mission = missions.wait(0.2)
            more = missions.wait(1.0)
            rejected = metric_value(bridge.metrics(), "uvla_ros2_bridge_missions_total", outcome="rejected")
        finally:
            stop.set()
            pub.join(10)
    assert bridge.stop() == 0 and sim.stop() == 0
    got = json.loads(reader.stdout)
    t = got["topics"]

    assert got["mission_sent"] and mission is not None
    assert mission.text == "survey the pillars" and mission.mission_id >= 100
    assert more is None and rejected == 1  # the empty one was refused and counted, not handed on

    matched = 0
    for o in t[rt.ODOM.template]:
        n = navs.get(o["stamp"])
        if n is None:
            continue
        matched += 1
        position, q = transforms.body_pose(n.position_ned_m, n.euler_rad)
        assert (o["frame"], o["child"]) == ("world", "auv0/base_link")
        assert o["position"] == pytest.approx(position, abs=1e-12)
        assert o["orientation"] == pytest.approx(q, abs=1e-12)
        assert o["linear"] == pytest.approx(transforms.frd_to_flu(n.velocity_body_mps), abs=1e-12)
        assert o["angular"] == pytest.approx(transforms.frd_to_flu(n.angular_velocity_body_radps), abs=1e-12)
    assert matched >= 3, (len(t[rt.ODOM.template]), len(navs))

    stamps = {o["stamp"]: o["position"] for o in t[rt.ODOM.template]}
    tfs = [x for m in t[rt.TF.template] for x in m]
    assert all((x["parent"], x["child"]) == ("world", "auv0/base_link") for x in tfs)
    assert any(x["stamp"] in stamps and x["translation"] == pytest.approx(stamps[x["stamp"]]) for x in tfs)
    (static,) = t[rt.TF_STATIC.template]
    assert [(x["parent"], x["child"], x["translation"]) for x in static] == [
        ("auv0/base_link", "auv0/camera", [0.2, 0.0, 0.0])
    ]
    clocks = t[rt.CLOCK.template]
    assert clocks and all(c in navs or c < max(navs) + 10**9 for c in clocks)  # sim time, not the wall clock

    for key, data in ((rt.IMAGE_RAW.template, raw), (rt.IMAGE_ENHANCED.template, enhanced)):
        imgs = t[key]
        assert len(imgs) >= 3 and all(i["frame"] == "auv0/camera" and i["format"] == "jpeg" for i in imgs)
        assert all(bytes.fromhex(i["data"]) == data for i in imgs)
    tau = load_vehicle("bluerov2_heavy").allocation_matrix() @ np.array(FORCES)
    w = t[rt.THRUST.template][0]
    assert w["frame"] == "auv0/base_link"
    assert w["force"] == pytest.approx(transforms.frd_to_flu(tau[:3])) and w["torque"] == pytest.approx(
        transforms.frd_to_flu(tau[3:])
    )
    d = t[rt.DECISION.template][0]
    assert d["reasoning"] == f"because {d['step']}" and d["decision"] == "left"
