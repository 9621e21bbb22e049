"""The bus's messages as ROS 2 messages, free of I/O (used by the bridge and by the bag export).

Frames and axes come from `shared.transforms` (world ENU, {v}/base_link FLU, {v}/camera optical), so a
ROS 2 listener, the Foxglove recording and the bag agree. Header stamps are the messages' own
`stamp_ns` (sim time in a simulation: use `use_sim_time` with `/clock`). Covariances are zero:
the simulator's state is exact.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

from cyclonedds.idl import IdlStruct

from services.ros2_bridge import idl
from services.ros2_bridge import topics as rt
from shared import keys, transforms
from shared.foxglove_view import body_wrench_flu
from shared.messages import CameraFrame, Decision, EnhancedFrame, NavState, SimClock, ThrusterCmd
from shared.wire import Message, to_jsonable

Out = list[tuple[rt.RosTopic, IdlStruct]]


def ros_time(ns: int) -> idl.Time:
    return idl.Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header(ns: int, frame_id: str) -> idl.Header:
    return idl.Header(stamp=ros_time(ns), frame_id=frame_id)


def _vec(v: Sequence[float]) -> idl.Vector3:
    return idl.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _quat(q: transforms.Quat) -> idl.Quaternion:
    return idl.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])


def transform_stamped(t: transforms.Transform, ns: int) -> idl.TransformStamped:
    return idl.TransformStamped(
        header=header(ns, t.parent),
        child_frame_id=t.child,
        transform=idl.Transform(translation=_vec(t.translation), rotation=_quat(t.rotation)),
    )


class Ros2Converter:
    """Consumes decoded bus messages; produces (ROS 2 topic, message) pairs. Stateless but for the
    vehicle: its id, thruster allocation and sensor mounts."""

    def __init__(
        self, vehicle_id: str, allocation: Sequence[Sequence[float]], mounts: Sequence[transforms.Mount]
    ) -> None:
        self.vehicle = vehicle_id
        self.allocation = [list(map(float, row)) for row in allocation]
        self.mounts = tuple(mounts)
        self.base = transforms.base_frame(vehicle_id)
        self.camera = transforms.camera_frame(vehicle_id)
        self.rejected = 0

    def static_tf(self, ns: int = 0) -> idl.TFMessage:
        mounts = [transform_stamped(m.transform(self.vehicle), ns) for m in self.mounts]
        return idl.TFMessage(transforms=mounts)  # type: ignore[arg-type]  # a list is what Cyclone packs

    def feed(self, topic: keys.Topic[Any], msg: Message) -> Out:
        if isinstance(msg, NavState):
            return self.nav(msg)
        if isinstance(msg, (CameraFrame, EnhancedFrame)):
            return self.image(msg, rt.IMAGE_RAW if isinstance(msg, CameraFrame) else rt.IMAGE_ENHANCED)
        if isinstance(msg, ThrusterCmd):
            return self.thrust(msg)
        if isinstance(msg, Decision):
            return [(rt.DECISION, idl.String(data=json.dumps(to_jsonable(msg))))]
        if isinstance(msg, SimClock):
            return [(rt.CLOCK, idl.Clock(clock=ros_time(msg.stamp_ns)))]
        return []

    def nav(self, n: NavState) -> Out:
        position, q = transforms.body_pose(n.position_ned_m, n.euler_rad)
        odom = idl.Odometry(
            header=header(n.stamp_ns, transforms.WORLD_FRAME),
            child_frame_id=self.base,
            pose=idl.PoseWithCovariance(pose=idl.Pose(position=idl.Point(*position), orientation=_quat(q))),
            twist=idl.TwistWithCovariance(
                twist=idl.Twist(
                    linear=_vec(transforms.frd_to_flu(n.velocity_body_mps)),
                    angular=_vec(transforms.frd_to_flu(n.angular_velocity_body_radps)),
                )
            ),
        )
        body = transforms.Transform(
            parent=transforms.WORLD_FRAME, child=self.base, translation=position, rotation=q
        )
        return [(rt.ODOM, odom), (rt.TF, idl.TFMessage(transforms=[transform_stamped(body, n.stamp_ns)]))]  # type: ignore[arg-type]

    def image(self, f: CameraFrame | EnhancedFrame, topic: rt.RosTopic) -> Out:
        if f.encoding not in ("jpeg", "png") or not f.data:
            return []  # raw pixels would be sensor_msgs/Image: the camera sends JPEG by default
        return [self.compressed(topic, f.stamp_ns, f.encoding, f.data)]

    def compressed(
        self, topic: rt.RosTopic, stamp_ns: int, fmt: str, data: bytes
    ) -> tuple[rt.RosTopic, IdlStruct]:
        return topic, idl.CompressedImage(header=header(stamp_ns, self.camera), format=fmt, data=data)  # type: ignore[arg-type]

    def thrust(self, t: ThrusterCmd) -> Out:
        if len(t.forces_n) != len(self.allocation[0]):
            self.rejected += 1
            return []
        force, torque = body_wrench_flu(self.allocation, t.forces_n)
        return [
            (
                rt.THRUST,
                idl.WrenchStamped(
                    header=header(t.stamp_ns, self.base),
                    wrench=idl.Wrench(force=_vec(force), torque=_vec(torque)),
                ),
            )
        ]
