"""The bridge's ROS 2 topics, defined once: name, type and QoS (the ROS side's key registry).

Names follow ROS conventions: one namespace per vehicle (`/auv0/...`), image_transport's
`<image>/compressed`, tf2's `/tf` and `/tf_static`, `/clock` for sim time. On DDS a ROS 2 topic
`/a/b` is the DDS topic `rt/a/b`.

QoS, chosen so ROS 2 tools connect with their defaults (a RELIABLE writer matches both RELIABLE
and BEST_EFFORT readers, the reverse does not; rviz2 and `ros2 topic echo` default to RELIABLE):
- state, images, thrust, decisions: RELIABLE, VOLATILE, KEEP_LAST (depth below);
- `/tf`: RELIABLE, VOLATILE, KEEP_LAST 100 (tf2_ros's dynamic broadcaster);
- `/tf_static`: RELIABLE, TRANSIENT_LOCAL, KEEP_LAST 1 (tf2_ros's static broadcaster: a late
  listener still gets the mounts);
- `/clock`: RELIABLE, VOLATILE, KEEP_LAST 1 (rclcpp's clock subscription is BEST_EFFORT: matches);
- the mission subscription: RELIABLE, VOLATILE, KEEP_LAST 10 (what `ros2 topic pub` offers).
"""

from __future__ import annotations

import dataclasses

from cyclonedds.idl import IdlStruct

from services.ros2_bridge import idl


@dataclasses.dataclass(frozen=True, kw_only=True)
class Qos:
    reliable: bool = True
    transient_local: bool = False
    depth: int = 10


@dataclasses.dataclass(frozen=True, kw_only=True)
class RosTopic:
    template: str  # `{v}` = the vehicle id
    type: type[IdlStruct]
    qos: Qos
    doc: str = ""

    def name(self, vehicle: str) -> str:
        return self.template.format(v=vehicle)

    def dds_name(self, vehicle: str) -> str:
        return "rt" + self.name(vehicle)

    @property
    def ros_type(self) -> str:
        return idl.ros_type(self.type)


ODOM = RosTopic(
    template="/{v}/odom",
    type=idl.Odometry,
    qos=Qos(depth=10),
    doc="nav/state: pose in world (ENU), twist in {v}/base_link (FLU)",
)
IMAGE_RAW = RosTopic(
    template="/{v}/camera/image_raw/compressed",
    type=idl.CompressedImage,
    qos=Qos(depth=5),
    doc="camera/raw (JPEG or PNG), frame {v}/camera (optical)",
)
IMAGE_ENHANCED = RosTopic(
    template="/{v}/camera/image_enhanced/compressed",
    type=idl.CompressedImage,
    qos=Qos(depth=5),
    doc="camera/enhanced, frame {v}/camera",
)
THRUST = RosTopic(
    template="/{v}/thrust",
    type=idl.WrenchStamped,
    qos=Qos(depth=10),
    doc="thrusters/cmd as the body wrench tau = B f, frame {v}/base_link (FLU)",
)
DECISION = RosTopic(
    template="/{v}/decision",
    type=idl.String,
    qos=Qos(depth=50),
    doc="decision: the cerebellum's step as JSON (reasoning, decision, velocity, sub-task, ...)",
)
TF = RosTopic(template="/tf", type=idl.TFMessage, qos=Qos(depth=100), doc="world -> {v}/base_link")
TF_STATIC = RosTopic(
    template="/tf_static",
    type=idl.TFMessage,
    qos=Qos(transient_local=True, depth=1),
    doc="{v}/base_link -> {v}/camera (and {v}/sonar once mounted)",
)
CLOCK = RosTopic(template="/clock", type=idl.Clock, qos=Qos(depth=1), doc="sim/clock (for use_sim_time)")
MISSION = RosTopic(
    template="/{v}/mission",
    type=idl.String,
    qos=Qos(depth=10),
    doc="in: a mission in plain language; the bridge hands it to the vehicle",
)

PUBLISHED: tuple[RosTopic, ...] = (ODOM, IMAGE_RAW, IMAGE_ENHANCED, THRUST, DECISION, TF, TF_STATIC, CLOCK)
SUBSCRIBED: tuple[RosTopic, ...] = (MISSION,)
