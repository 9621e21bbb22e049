"""The bridge's CDR types are ROS 2's: each message the converter makes serializes (Cyclone DDS) to
the very bytes rosbags' own ROS 2 definitions give, and reads back with them."""

from __future__ import annotations

import json

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from services.ros2_bridge import topics as rt
from services.ros2_bridge.convert import Ros2Converter
from shared import keys, transforms
from shared.messages import CameraFrame, Decision, EnhancedFrame, SimClock, ThrusterCmd
from shared.vehicle import load_vehicle
from tests.recorder.mcap_check import jpeg, nav

B = load_vehicle("bluerov2_heavy").allocation_matrix()
CONV = Ros2Converter(
    "auv0", B.tolist(), transforms.SensorMounts(sonar_position_m=(0.3, 0.0, 0.1)).mounts("auv0")
)


def samples() -> list[tuple[rt.RosTopic, object]]:
    out = CONV.nav(nav(123))
    out += CONV.feed(keys.CAMERA_RAW, CameraFrame(stamp_ns=5, seq=1, width=32, height=24, data=jpeg()))
    out += CONV.feed(
        keys.CAMERA_ENHANCED, EnhancedFrame(stamp_ns=5, seq=1, width=32, height=24, data=jpeg(9))
    )
    out += CONV.feed(keys.THRUSTERS_CMD, ThrusterCmd(stamp_ns=7, forces_n=tuple(float(i) for i in range(8))))
    out += CONV.feed(
        keys.DECISION, Decision(stamp_ns=9, step=3, reasoning="the pillar is ahead", decision="forward")
    )
    out += CONV.feed(keys.SIM_CLOCK, SimClock(stamp_ns=3_000_000_007, step=150))
    out.append((rt.TF_STATIC, CONV.static_tf()))
    return out


@pytest.mark.parametrize("store", [Stores.ROS2_HUMBLE, Stores.ROS2_JAZZY])
def test_cdr_bytes_are_ros2s(store: Stores) -> None:
    ts = get_typestore(store)
    seen = set()
    for topic, msg in samples():
        data = msg.serialize()  # type: ignore[attr-defined]
        back = ts.deserialize_cdr(data, topic.ros_type)
        assert ts.serialize_cdr(back, topic.ros_type) == data, topic.ros_type
        seen.add(topic.ros_type)
    assert seen == {t.ros_type for t in rt.PUBLISHED}


def test_converted_values() -> None:
    ts = get_typestore(Stores.ROS2_HUMBLE)
    by = {t.template: m for t, m in samples()}
    odom = ts.deserialize_cdr(by[rt.ODOM.template].serialize(), "nav_msgs/msg/Odometry")  # type: ignore[attr-defined]
    n = nav(123)
    position, q = transforms.body_pose(n.position_ned_m, n.euler_rad)
    p = odom.pose.pose
    assert (odom.header.stamp.sec, odom.header.stamp.nanosec) == (2, 460_000_000)
    assert (p.position.x, p.position.y, p.position.z) == pytest.approx(position)
    assert (p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w) == pytest.approx(q)
    assert odom.twist.twist.linear.y == pytest.approx(-n.velocity_body_mps[1])  # starboard -> left
    img = ts.deserialize_cdr(by[rt.IMAGE_RAW.template].serialize(), "sensor_msgs/msg/CompressedImage")  # type: ignore[attr-defined]
    assert bytes(img.data) == jpeg() and img.format == "jpeg" and img.header.frame_id == "auv0/camera"
    w = ts.deserialize_cdr(by[rt.THRUST.template].serialize(), "geometry_msgs/msg/WrenchStamped")  # type: ignore[attr-defined]
    tau = B @ np.arange(8.0)
    assert (w.wrench.force.x, w.wrench.force.y, w.wrench.torque.z) == pytest.approx(
        (tau[0], -tau[1], -tau[5])
    )
    s = ts.deserialize_cdr(by[rt.DECISION.template].serialize(), "std_msgs/msg/String")  # type: ignore[attr-defined]
    assert json.loads(s.data)["reasoning"] == "the pillar is ahead"
    static = ts.deserialize_cdr(by[rt.TF_STATIC.template].serialize(), "tf2_msgs/msg/TFMessage")  # type: ignore[attr-defined]
    assert [t.child_frame_id for t in static.transforms] == ["auv0/camera", "auv0/sonar"]


def test_bad_input_is_dropped_not_converted() -> None:
    assert CONV.feed(keys.THRUSTERS_CMD, ThrusterCmd(forces_n=(1.0, 2.0))) == []  # wrong thruster count
    assert CONV.rejected >= 1
    assert (
        CONV.feed(keys.CAMERA_RAW, CameraFrame(seq=1, width=2, height=2, encoding="bgr8", data=b"\0" * 12))
        == []
    )
