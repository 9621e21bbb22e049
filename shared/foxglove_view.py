"""The channels a recording and the live view carry, free of I/O: the project's own messages as
JSON, and Foxglove's well-known schemas derived from them, so Foxglove's default panels work with
no custom panel.

Both the recorder (MCAP) and the live view (Foxglove WebSocket) feed every decoded bus message to
`FoxgloveView.feed` and write what comes out; the bytes are the same in both. Foxglove messages
are built and encoded (protobuf) by Foxglove's own SDK (`foxglove.messages`), and their schemas
come from it too, so no schema is written by hand here except the two plottable JSON channels.

Channels (`{v}` the vehicle id, frames in `shared.transforms`):

    /tf                                foxglove.FrameTransforms  world -> {v}/base_link -> {v}/camera (+ sonar)
    /uvla/{v}/pose                     foxglove.PoseInFrame      the vehicle in `world`, every nav/state
    /uvla/{v}/trail                    foxglove.PosesInFrame     the path so far, every `trail_period_s`
    /uvla/{v}/scene                    foxglove.SceneUpdate      the tank, the scenario's objects, the goal zone
    /uvla/{v}/log                      foxglove.Log              decisions, sub-task changes, plans, outcome
    /uvla/{v}/camera/raw/image         foxglove.CompressedImage  frame_id {v}/camera (or RawImage for raw pixels)
    /uvla/{v}/camera/raw/calibration   foxglove.CameraCalibration (also for camera/enhanced)
    /uvla/{v}/sonar/image/image        foxglove.CompressedImage  the sonar fan (shared/sonar_fan.py), frame_id {v}/sonar
    /uvla/{v}/control                  uvla.ControlReference (JSON) velocity references and measured rates
    /uvla/{v}/thrust                   uvla.Wrench (JSON)        the body wrench tau = B f (FLU) and f

Time: every Foxglove message is stamped with the log time its source message got (`LogClock`),
so images, poses and transforms of one instant line up in Foxglove's timeline.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
from collections.abc import Callable, Sequence
from typing import Any, Literal, Protocol

import foxglove.messages as fm

from shared import keys, transforms
from shared.config import ConfigError
from shared.messages import (
    CameraFrame,
    Decision,
    EnhancedFrame,
    Episode,
    LinkState,
    Mission,
    MotionCmd,
    MotionStatus,
    NavState,
    Plan,
    PlanRequest,
    SimClock,
    SonarImage,
    ThrusterCmd,
)
from shared.motion import Profile, make_profile
from shared.scenario import Scenario, WorldObject
from shared.wire import Message, Struct, json_schema, to_jsonable

log = logging.getLogger("uvla.foxglove_view")

Vec3 = tuple[float, float, float]
TF_TOPIC = "/tf"
SECOND_NS = 1_000_000_000


@dataclasses.dataclass(frozen=True)
class Sample:
    """One message of one channel, encoded, with everything a writer needs to declare the channel."""

    topic: str
    schema_name: str
    schema_encoding: str  # "protobuf" | "jsonschema"
    schema_data: bytes
    message_encoding: str  # "protobuf" | "json"
    data: bytes
    log_ns: int
    publish_ns: int


@dataclasses.dataclass(frozen=True, kw_only=True)
class FoxgloveViewConfig:
    """What the view needs to know that the bus does not say (nested in the recorder's and the live view's config)."""

    log_time: Literal["sim", "wall"] = "sim"  # sim: log time is sim time (a simulator drives the clock)
    scenario: str = ""  # the world to draw; "" = the one the simulator's episodes name
    vehicle: str = "bluerov2_heavy"  # vehicle file: its thruster allocation gives the thrust wrench
    mounts: transforms.SensorMounts = dataclasses.field(default_factory=transforms.SensorMounts)
    camera_fov_deg: float = 80.0  # horizontal, for the camera calibration
    trail_period_s: float = 0.5  # sim seconds between trail messages
    trail_spacing_m: float = 0.05  # the trail keeps a pose each time the vehicle moved this far
    trail_max_poses: int = 4000  # beyond this the trail is thinned (every other pose dropped)
    scene_period_s: float = 5.0  # the scene is sent again this often, so a late viewer or a seek sees it

    def __post_init__(self) -> None:
        if not 10.0 <= self.camera_fov_deg <= 170.0:
            raise ConfigError("foxglove.camera_fov_deg: must be in [10, 170]")
        for name in ("trail_period_s", "trail_spacing_m", "scene_period_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"foxglove.{name}: must be > 0")
        if self.trail_max_poses < 2:
            raise ConfigError("foxglove.trail_max_poses: must be >= 2")


@dataclasses.dataclass(frozen=True)
class FoxgloveTopics:
    """The Foxglove channel names of one vehicle (the layout file and the tests read them from here)."""

    tf: str
    pose: str
    trail: str
    scene: str
    log: str
    control: str
    thrust: str
    raw_image: str
    enhanced_image: str
    raw_calibration: str
    enhanced_calibration: str
    snapshot_image: str
    sonar_image: str

    @classmethod
    def of(cls, vehicle: str) -> FoxgloveTopics:
        base = f"/uvla/{vehicle}"
        raw, enhanced = own_topic(keys.CAMERA_RAW, vehicle), own_topic(keys.CAMERA_ENHANCED, vehicle)
        return cls(
            tf=TF_TOPIC,
            pose=f"{base}/pose",
            trail=f"{base}/trail",
            scene=f"{base}/scene",
            log=f"{base}/log",
            control=f"{base}/control",
            thrust=f"{base}/thrust",
            raw_image=f"{raw}/image",
            enhanced_image=f"{enhanced}/image",
            raw_calibration=f"{raw}/calibration",
            enhanced_calibration=f"{enhanced}/calibration",
            snapshot_image=f"{own_topic(keys.UPLINK_PLAN_REQUEST, vehicle)}/image",
            sonar_image=f"{own_topic(keys.SONAR_IMAGE, vehicle)}/image",
        )


def own_topic(topic: keys.Topic[Any], vehicle: str) -> str:
    """The recording's channel name of a bus topic: its key without the bus prefix, with a leading '/'."""
    return "/" + topic.template.format(v=vehicle)


# --- time ------------------------------------------------------------------------------------


class LogClock:
    """Log time of a recording or a live view.

    "sim": sim time. The simulator's `sim/clock` sets it; a message stamped on the sim timeline
    (0 < stamp <= sim time + 1 s) keeps its own stamp, so an image lines up with the pose it was
    rendered from; anything else (a shore service's wall-clock stamp, an unstamped mission) gets
    the sim time at which it arrived. "wall": the receiver's wall clock (a real vehicle).
    """

    AHEAD_NS = SECOND_NS

    def __init__(self, mode: Literal["sim", "wall"] = "sim") -> None:
        self.mode = mode
        self.sim_ns = 0

    def log_ns(self, msg: Message, wall_ns: int) -> int:
        if self.mode == "wall":
            return wall_ns
        if isinstance(msg, SimClock):
            self.sim_ns = msg.stamp_ns
            return msg.stamp_ns
        s = msg.stamp_ns
        return s if 0 < s <= self.sim_ns + self.AHEAD_NS else self.sim_ns


# --- encoding --------------------------------------------------------------------------------


class _FoxgloveMessage(Protocol):
    def encode(self) -> bytes: ...


@functools.cache
def _proto_schema(cls: Any) -> tuple[str, str, bytes]:
    s = cls.get_schema()
    return s.name, s.encoding, bytes(s.data)


_JSON_SCHEMAS: dict[type, bytes] = {}


def _json_schema_bytes(cls: type[Struct]) -> bytes:
    out = _JSON_SCHEMAS.get(cls)
    if out is None:
        out = _JSON_SCHEMAS[cls] = json.dumps(json_schema(cls)).encode()
    return out


def proto_sample(topic: str, msg: _FoxgloveMessage, log_ns: int, publish_ns: int | None = None) -> Sample:
    name, enc, data = _proto_schema(type(msg))
    return Sample(
        topic, name, enc, data, "protobuf", msg.encode(), log_ns, log_ns if publish_ns is None else publish_ns
    )


def json_sample(
    topic: str,
    schema_name: str,
    schema: bytes,
    body: dict[str, Any],
    log_ns: int,
    publish_ns: int | None = None,
) -> Sample:
    return Sample(
        topic,
        schema_name,
        "jsonschema",
        schema,
        "json",
        json.dumps(body).encode(),
        log_ns,
        log_ns if publish_ns is None else publish_ns,
    )


def own_sample(topic: str, msg: Message, log_ns: int) -> Sample:
    """The project's own channel for a message: its fields as JSON (bytes as their length)."""
    cls = type(msg)
    return json_sample(topic, cls.SCHEMA, _json_schema_bytes(cls), to_jsonable(msg), log_ns, msg.stamp_ns)


def timestamp(ns: int) -> fm.Timestamp:
    return fm.Timestamp(ns // SECOND_NS, ns % SECOND_NS)


def _stamp_json(ns: int) -> dict[str, int]:
    return {"sec": ns // SECOND_NS, "nsec": ns % SECOND_NS}


def _v3(v: Sequence[float]) -> fm.Vector3:
    return fm.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _p3(v: Sequence[float]) -> fm.Point3:
    return fm.Point3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _q(q: transforms.Quat) -> fm.Quaternion:
    return fm.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])


def _pose(position: Sequence[float], q: transforms.Quat = transforms.IDENTITY) -> fm.Pose:
    return fm.Pose(position=_v3(position), orientation=_q(q))


def _color(rgb: Sequence[int], a: float = 1.0) -> fm.Color:
    return fm.Color(r=rgb[0] / 255.0, g=rgb[1] / 255.0, b=rgb[2] / 255.0, a=a)


def frame_transform(t: transforms.Transform, stamp_ns: int) -> fm.FrameTransform:
    return fm.FrameTransform(
        timestamp=timestamp(stamp_ns),
        parent_frame_id=t.parent,
        child_frame_id=t.child,
        translation=_v3(t.translation),
        rotation=_q(t.rotation),
    )


# --- the plottable JSON channels ---------------------------------------------------------------

_STAMP = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
    "required": ["sec", "nsec"],
}
_XYZ = {"type": "object", "properties": {a: {"type": "number"} for a in "xyz"}, "required": ["x", "y", "z"]}
_NUM = {"type": "number"}
CONTROL_SCHEMA = {
    "title": "uvla.ControlReference",
    "description": "The running motion command's velocity reference (shared/motion.py) beside the measured body "
    "rates; project axes (FRD body: yaw rate > 0 turns right)",
    "type": "object",
    "properties": {
        "timestamp": _STAMP,
        "cmd_id": {"type": "integer"},
        "direction": {"type": "string"},
        "velocity": {"type": "string"},
        "phase": {"type": "string"},
        "profile_t_s": _NUM | {"description": "s since the command's motion started"},
        "surge_ref_mps": _NUM,
        "surge_mps": _NUM,
        "sway_mps": _NUM,
        "yaw_rate_ref_radps": _NUM,
        "yaw_rate_radps": _NUM,
        "residual_speed_mps": _NUM,
        "energy_j": _NUM,
    },
    "required": ["timestamp", "cmd_id", "phase", "surge_ref_mps", "yaw_rate_ref_radps"],
}
WRENCH_SCHEMA = {
    "title": "uvla.Wrench",
    "description": "Commanded thrust as the body wrench tau = B f (N, N m) in frame_id (FLU), and the per-thruster "
    "forces f (N)",
    "type": "object",
    "properties": {
        "timestamp": _STAMP,
        "frame_id": {"type": "string"},
        "force": _XYZ,
        "torque": _XYZ,
        "forces_n": {"type": "array", "items": _NUM},
        "source": {"type": "string"},
    },
    "required": ["timestamp", "frame_id", "force", "torque", "forces_n"],
}
_CONTROL_SCHEMA_BYTES = json.dumps(CONTROL_SCHEMA).encode()
_WRENCH_SCHEMA_BYTES = json.dumps(WRENCH_SCHEMA).encode()


def body_wrench_flu(allocation: Sequence[Sequence[float]], forces_n: Sequence[float]) -> tuple[Vec3, Vec3]:
    """(force, torque) of tau = B f, from the vehicle file's FRD body axes to FLU."""
    tau = [sum(float(row[j]) * float(forces_n[j]) for j in range(len(forces_n))) for row in allocation]
    return transforms.frd_to_flu(tau[0:3]), transforms.frd_to_flu(tau[3:6])


# --- the scene ---------------------------------------------------------------------------------

GOAL_RGB = (40, 200, 90)
AVOID_RGB = (230, 50, 40)


def _ring(
    a: tuple[float, float], b: tuple[float, float], radius_m: float, depth_m: float, n: int = 48
) -> list[fm.Point3]:
    """The outline (ENU) of the points `radius_m` from segment a-b (NED x, y) at a depth: a circle when a == b."""
    heading = math.atan2(b[1] - a[1], b[0] - a[0]) if a != b else 0.0
    half = n // 2
    pts = []
    for (cx, cy), start in ((b, heading - math.pi / 2), (a, heading + math.pi / 2)):
        for i in range(half + 1):
            ang = start + math.pi * i / half
            pts.append(
                _p3(
                    transforms.ned_to_enu(
                        (cx + radius_m * math.cos(ang), cy + radius_m * math.sin(ang), depth_m)
                    )
                )
            )
    return pts


def _segment(o: WorldObject) -> tuple[tuple[float, float], tuple[float, float], float]:
    """(a, b, half thickness) of an object as the scenario measures distance to it (NED x, y)."""
    px, py = o.position_m
    if o.kind == "board":
        hx, hy = -math.sin(o.facing_rad), math.cos(o.facing_rad)
        return (
            (px - hx * o.width_m / 2, py - hy * o.width_m / 2),
            (px + hx * o.width_m / 2, py + hy * o.width_m / 2),
            o.thickness_m / 2,
        )
    if o.kind == "wall" and o.end_m is not None:
        return (px, py), (float(o.end_m[0]), float(o.end_m[1])), o.thickness_m / 2
    return (px, py), (px, py), o.radius_m


def _object_entity(o: WorldObject, sc: Scenario, stamp: fm.Timestamp) -> fm.SceneEntity:
    depth = sc.tank.floor_depth_m
    color = _color(o.color_rgb)
    cubes: list[fm.CubePrimitive] = []
    cylinders: list[fm.CylinderPrimitive] = []
    spheres: list[fm.SpherePrimitive] = []
    label_z = 0.3
    if o.kind == "pillar":
        h = o.height_m if o.height_m > 0 else depth
        centre = transforms.ned_to_enu((*o.position_m, depth - h / 2))
        cylinders.append(
            fm.CylinderPrimitive(
                pose=_pose(centre),
                size=_v3((2 * o.radius_m, 2 * o.radius_m, h)),
                bottom_scale=1.0,
                top_scale=1.0,
                color=color,
            )
        )
        label_z = centre[2] + h / 2 + 0.3
    elif o.kind in ("board", "wall"):
        a, b, half = _segment(o)
        length = math.hypot(b[0] - a[0], b[1] - a[1])
        yaw = transforms.ned_yaw_to_enu(math.atan2(b[1] - a[1], b[0] - a[0]))
        h = o.height_m if (o.kind == "board" and o.height_m > 0) else depth
        z = o.z_m if o.kind == "board" else depth / 2
        centre = transforms.ned_to_enu(((a[0] + b[0]) / 2, (a[1] + b[1]) / 2, z))
        cubes.append(
            fm.CubePrimitive(
                pose=_pose(centre, transforms.yaw_quat(yaw)), size=_v3((length, 2 * half, h)), color=color
            )
        )
        label_z = centre[2] + h / 2 + 0.3
    else:  # buoy, and any kind a newer scenario adds: a sphere where it is
        centre = transforms.ned_to_enu((*o.position_m, o.z_m))
        spheres.append(fm.SpherePrimitive(pose=_pose(centre), size=_v3((2 * o.radius_m,) * 3), color=color))
        label_z = centre[2] + o.radius_m + 0.3
    x, y, _ = transforms.ned_to_enu((*o.position_m, 0.0))
    text = o.id + (f" '{o.letter}'" if o.letter else "") + (" (avoid)" if o.id in sc.success.avoid else "")
    texts = [
        fm.TextPrimitive(
            pose=_pose((x, y, label_z)),
            billboard=True,
            font_size=14.0,
            scale_invariant=True,
            color=_color((255, 255, 255)),
            text=text,
        )
    ]
    lines = []
    if o.id in sc.success.avoid:
        a, b, half = _segment(o)
        lines.append(
            fm.LinePrimitive(
                type=fm.LinePrimitiveLineType.LineLoop,
                thickness=0.02,
                points=_ring(a, b, half + sc.success.clearance_m, sc.start.position_m[2]),
                color=_color(AVOID_RGB, 0.9),
            )
        )
    return fm.SceneEntity(
        timestamp=stamp,
        frame_id=transforms.WORLD_FRAME,
        id=f"object/{o.id}",
        metadata=[fm.KeyValuePair(key="kind", value=o.kind)],
        cubes=cubes,
        cylinders=cylinders,
        spheres=spheres,
        texts=texts,
        lines=lines,
    )


def scene_update(sc: Scenario, stamp_ns: int) -> fm.SceneUpdate:
    """The scenario's world in `world` (ENU): the tank (floor, walls, surface), every object, the goal zone."""
    stamp = timestamp(stamp_ns)
    t = sc.tank
    depth = t.floor_depth_m
    cx, cy = (t.x_min_m + t.x_max_m) / 2, (t.y_min_m + t.y_max_m) / 2
    dx, dy = t.x_max_m - t.x_min_m, t.y_max_m - t.y_min_m
    floor = fm.CubePrimitive(
        pose=_pose(transforms.ned_to_enu((cx, cy, depth + 0.01))),
        size=_v3((dy, dx, 0.02)),
        color=_color(t.floor_rgb),
    )
    surface = fm.CubePrimitive(
        pose=_pose(transforms.ned_to_enu((cx, cy, 0.0))),
        size=_v3((dy, dx, 0.005)),
        color=_color((60, 140, 200), 0.12),
    )
    corners = [(t.x_min_m, t.y_min_m), (t.x_max_m, t.y_min_m), (t.x_max_m, t.y_max_m), (t.x_min_m, t.y_max_m)]
    lines = []
    if not t.open_water:
        for z in (0.0, depth):
            lines.append(
                fm.LinePrimitive(
                    type=fm.LinePrimitiveLineType.LineLoop,
                    thickness=0.03,
                    points=[_p3(transforms.ned_to_enu((x, y, z))) for x, y in corners],
                    color=_color((200, 200, 210), 0.8),
                )
            )
        lines.append(
            fm.LinePrimitive(
                type=fm.LinePrimitiveLineType.LineList,
                thickness=0.03,
                points=[_p3(transforms.ned_to_enu((x, y, z))) for x, y in corners for z in (0.0, depth)],
                color=_color((200, 200, 210), 0.8),
            )
        )
    entities = [
        fm.SceneEntity(
            timestamp=stamp,
            frame_id=transforms.WORLD_FRAME,
            id="tank",
            metadata=[fm.KeyValuePair(key="scenario", value=sc.name)],
            cubes=[floor, surface],
            lines=lines,
        )
    ]
    entities += [_object_entity(o, sc, stamp) for o in sc.objects]
    if sc.success.goal:
        g = sc.object(sc.success.goal)
        a, b, half = _segment(g)
        z = sc.start.position_m[2]
        gx, gy, _ = transforms.ned_to_enu((*g.position_m, z))
        entities.append(
            fm.SceneEntity(
                timestamp=stamp,
                frame_id=transforms.WORLD_FRAME,
                id="goal",
                metadata=[
                    fm.KeyValuePair(key="goal", value=g.id),
                    fm.KeyValuePair(key="radius_m", value=str(sc.success.goal_radius_m)),
                ],
                lines=[
                    fm.LinePrimitive(
                        type=fm.LinePrimitiveLineType.LineLoop,
                        thickness=0.04,
                        points=_ring(a, b, half + sc.success.goal_radius_m, z),
                        color=_color(GOAL_RGB),
                    )
                ],
                texts=[
                    fm.TextPrimitive(
                        pose=_pose((gx, gy, -z + 0.2)),
                        billboard=True,
                        font_size=14.0,
                        scale_invariant=True,
                        color=_color(GOAL_RGB),
                        text=f"goal: {g.id}",
                    )
                ],
            )
        )
    return fm.SceneUpdate(
        deletions=[fm.SceneEntityDeletion(timestamp=stamp, type=fm.SceneEntityDeletionType.All)],
        entities=entities,
    )


# --- the view ----------------------------------------------------------------------------------

ScenarioLookup = Callable[[str], Scenario | None]


class FoxgloveView:
    """Turns the bus's messages into Foxglove channels. Consumes every decoded message with its log
    time; produces `Sample`s. Keeps only what it needs between messages (the trail, the last pose,
    the running command); no I/O: the scenario arrives through `lookup`."""

    def __init__(
        self,
        config: FoxgloveViewConfig,
        vehicle_id: str,
        allocation: Sequence[Sequence[float]],
        lookup: ScenarioLookup,
        scenario: Scenario | None = None,
    ) -> None:
        self.config = config
        self.vehicle = vehicle_id
        self.topics = FoxgloveTopics.of(vehicle_id)
        self.allocation = [list(map(float, row)) for row in allocation]
        self.lookup = lookup
        self.scenario = scenario
        self._pinned = scenario is not None  # a configured scenario is never replaced by an episode's
        self._tried: set[str] = set()
        self.mounts = config.mounts.mounts(vehicle_id)
        self.base = transforms.base_frame(vehicle_id)
        self.camera = transforms.camera_frame(vehicle_id)
        self.sonar = transforms.sonar_frame(vehicle_id)
        self._scene_ns: int | None = None
        self._trail: list[fm.Pose] = []
        self._trail_last: Vec3 | None = None
        self._trail_ns: int | None = None
        self._nav: NavState | None = None
        self._profiles: dict[int, Profile] = {}
        self._starts: dict[int, int] = {}
        self._sub_task: int | None = None
        self._episode: tuple[str, int] | None = None
        self._link: tuple[str, bool] | None = None
        self.rejected = 0
        self._handlers: dict[type, Callable[[str, Any, int], list[Sample]]] = {
            NavState: self._on_nav,
            CameraFrame: self._on_frame,
            EnhancedFrame: self._on_frame,
            PlanRequest: self._on_plan_request,
            Decision: self._on_decision,
            Plan: self._on_plan,
            Mission: self._on_mission,
            Episode: self._on_episode,
            MotionCmd: self._on_motion_cmd,
            MotionStatus: self._on_motion_status,
            ThrusterCmd: self._on_thrust,
            LinkState: self._on_link,
            SonarImage: self._on_sonar_image,
        }

    def feed(self, topic: keys.Topic[Any], msg: Message, log_ns: int) -> list[Sample]:
        """The Foxglove samples one bus message gives (often none)."""
        if topic.side is keys.Side.SHORE:
            return []  # the vehicle-side twin of a shore message is what the vehicle acted on
        handler = self._handlers.get(type(msg))
        if handler is None:
            return []
        return handler(own_topic(topic, self.vehicle), msg, log_ns)

    # -- pose, trail, transforms, scene
    def static_transforms(self) -> list[transforms.Transform]:
        return [m.transform(self.vehicle) for m in self.mounts]

    def _on_nav(self, _name: str, nav: NavState, log_ns: int) -> list[Sample]:
        self._nav = nav
        position, q = transforms.body_pose(nav.position_ned_m, nav.euler_rad)
        body = transforms.Transform(
            parent=transforms.WORLD_FRAME, child=self.base, translation=position, rotation=q
        )
        # The sensor mounts travel with every pose: a viewer that seeks or joins late has the whole tree.
        tfs = fm.FrameTransforms(
            transforms=[frame_transform(t, log_ns) for t in (body, *self.static_transforms())]
        )
        pose = _pose(position, q)
        out = [
            proto_sample(self.topics.tf, tfs, log_ns),
            proto_sample(
                self.topics.pose,
                fm.PoseInFrame(timestamp=timestamp(log_ns), frame_id=transforms.WORLD_FRAME, pose=pose),
                log_ns,
            ),
        ]
        if self._trail_last is None or math.dist(self._trail_last, position) >= self.config.trail_spacing_m:
            self._trail.append(pose)
            self._trail_last = position
            if len(self._trail) > self.config.trail_max_poses:
                self._trail = self._trail[::2] + ([] if len(self._trail) % 2 else [self._trail[-1]])
        if self._trail_ns is None or log_ns - self._trail_ns >= self.config.trail_period_s * SECOND_NS:
            self._trail_ns = log_ns
            out.append(
                proto_sample(
                    self.topics.trail,
                    fm.PosesInFrame(
                        timestamp=timestamp(log_ns), frame_id=transforms.WORLD_FRAME, poses=list(self._trail)
                    ),
                    log_ns,
                )
            )
        out += self._scene_if_due(log_ns)
        return out

    def _scene_if_due(self, log_ns: int) -> list[Sample]:
        if self.scenario is None:
            return []
        if self._scene_ns is not None and log_ns - self._scene_ns < self.config.scene_period_s * SECOND_NS:
            return []
        self._scene_ns = log_ns
        return [proto_sample(self.topics.scene, scene_update(self.scenario, log_ns), log_ns)]

    # -- images
    def _on_frame(self, name: str, f: CameraFrame | EnhancedFrame, log_ns: int) -> list[Sample]:
        if not f.data:
            return []
        stamp = timestamp(log_ns)
        img: fm.CompressedImage | fm.RawImage
        if f.encoding in ("jpeg", "png"):
            img = fm.CompressedImage(timestamp=stamp, frame_id=self.camera, data=f.data, format=f.encoding)
        else:
            channels = 3 if f.encoding == "bgr8" else 1
            if len(f.data) != f.width * f.height * channels:
                self.rejected += 1
                log.warning("raw frame size does not match its header", extra={"topic": name, "seq": f.seq})
                return []
            img = fm.RawImage(
                timestamp=stamp,
                frame_id=self.camera,
                width=f.width,
                height=f.height,
                encoding=f.encoding,
                step=f.width * channels,
                data=f.data,
            )
        focal = f.width / 2.0 / math.tan(math.radians(self.config.camera_fov_deg) / 2.0)
        cx, cy = f.width / 2.0, f.height / 2.0
        cal = fm.CameraCalibration(
            timestamp=stamp,
            frame_id=self.camera,
            width=f.width,
            height=f.height,
            distortion_model="plumb_bob",
            D=[0.0] * 5,
            K=[focal, 0, cx, 0, focal, cy, 0, 0, 1],
            R=[1, 0, 0, 0, 1, 0, 0, 0, 1],
            P=[focal, 0, cx, 0, 0, focal, cy, 0, 0, 0, 1, 0],
        )
        # publish_ns = the frame's own stamp: a reader pairs the image with its frame record by it.
        return [
            proto_sample(f"{name}/image", img, log_ns, f.stamp_ns),
            proto_sample(f"{name}/calibration", cal, log_ns, f.stamp_ns),
        ]

    def _on_sonar_image(self, name: str, s: SonarImage, log_ns: int) -> list[Sample]:
        """The fan as it was published (a top-down picture in the sonar head's frame)."""
        if not s.data or s.encoding not in ("jpeg", "png"):
            return []
        img = fm.CompressedImage(
            timestamp=timestamp(log_ns), frame_id=self.sonar, data=s.data, format=s.encoding
        )
        # publish_ns = the image's stamp: a reader pairs the picture with its SonarImage record by it.
        return [proto_sample(f"{name}/image", img, log_ns, s.stamp_ns)]

    def _on_plan_request(self, name: str, r: PlanRequest, log_ns: int) -> list[Sample]:
        if not r.snapshot:
            return []
        img = fm.CompressedImage(
            timestamp=timestamp(log_ns), frame_id=self.camera, data=r.snapshot, format="jpeg"
        )
        return [proto_sample(f"{name}/image", img, log_ns, r.stamp_ns)]

    # -- the log: decisions, sub-tasks, plans, missions, outcome
    def _log(self, log_ns: int, level: fm.LogLevel, who: str, text: str) -> Sample:
        return proto_sample(
            self.topics.log, fm.Log(timestamp=timestamp(log_ns), level=level, message=text, name=who), log_ns
        )

    def _on_decision(self, _name: str, d: Decision, log_ns: int) -> list[Sample]:
        out = []
        if d.sub_task_index != self._sub_task:
            self._sub_task = d.sub_task_index
            out.append(
                self._log(
                    log_ns,
                    fm.LogLevel.Info,
                    "cerebellum/sub_task",
                    f"now on sub-task {d.sub_task_index}: {d.sub_task}",
                )
            )
        flags = " [sub-task done]" if d.sub_task_done else ""
        flags += " [MISSION DONE]" + (f" answer={d.answer!r}" if d.answer else "") if d.mission_done else ""
        flags += f" [fallback: {d.fallback_reason}]" if d.fallback else ""
        text = (
            f"step {d.step} | sub-task {d.sub_task_index}: {d.sub_task} | {d.decision} {d.velocity}{flags}"
            f" | {d.model or d.mode} {d.latency_ms:.0f} ms\n{d.reasoning}"
        )
        out.append(
            self._log(log_ns, fm.LogLevel.Warning if d.fallback else fm.LogLevel.Info, "cerebellum", text)
        )
        if d.sub_task_done:
            out.append(
                self._log(
                    log_ns,
                    fm.LogLevel.Info,
                    "cerebellum/sub_task",
                    f"sub-task {d.sub_task_index} done: {d.sub_task} - {d.reasoning}",
                )
            )
        return out

    def _on_plan(self, _name: str, p: Plan, log_ns: int) -> list[Sample]:
        if not p.ok:
            return [self._log(log_ns, fm.LogLevel.Warning, "cloud_brain", f"plan refused: {p.refusal}")]
        steps = "\n".join(
            f"  {i}. {s.instruction}" + (f" (done when: {s.done_when})" if s.done_when else "")
            for i, s in enumerate(p.sub_tasks)
        )
        text = f"plan from {p.model or 'cloud brain'} for {p.mission!r}:\n{steps}\nreasoning: {p.reasoning}"
        return [self._log(log_ns, fm.LogLevel.Info, "cloud_brain", text)]

    def _on_mission(self, _name: str, m: Mission, log_ns: int) -> list[Sample]:
        return [self._log(log_ns, fm.LogLevel.Info, "mission", f"mission {m.mission_id}: {m.text}")]

    def _on_episode(self, _name: str, e: Episode, log_ns: int) -> list[Sample]:
        out = []
        if not self._pinned and e.scenario and e.scenario not in self._tried:
            self._tried.add(e.scenario)
            found = self.lookup(e.scenario)
            if found is not None and (self.scenario is None or found.name != self.scenario.name):
                self.scenario = found
                self._scene_ns = None
        out += self._scene_if_due(log_ns)
        key = (e.status, e.collisions)
        if key != self._episode:
            if self._episode is not None and e.collisions > self._episode[1]:
                out.append(
                    self._log(log_ns, fm.LogLevel.Warning, "sim", f"collision ({e.collisions} in all)")
                )
            if e.status != "running":
                level = fm.LogLevel.Info if e.status == "success" else fm.LogLevel.Error
                out.append(
                    self._log(
                        log_ns,
                        level,
                        "sim",
                        f"episode {e.status}: {e.reason} (sim {e.elapsed_s:.1f} s, "
                        f"path {e.path_length_m:.2f} m, {e.collisions} collisions)",
                    )
                )
            self._episode = key
        return out

    def _on_link(self, _name: str, s: LinkState, log_ns: int) -> list[Sample]:
        key = (s.profile, s.surfaced)
        if key == self._link:
            return []
        self._link = key
        return [
            self._log(
                log_ns,
                fm.LogLevel.Info,
                "link",
                f"link {s.profile} ({'surfaced' if s.surfaced else 'submerged'})",
            )
        ]

    # -- control: references, thrust
    def _on_motion_cmd(self, _name: str, c: MotionCmd, _log_ns: int) -> list[Sample]:
        self._profiles[c.cmd_id] = make_profile(c.direction, c.velocity)
        if len(self._profiles) > 64:  # only the running command matters; keep a few for late statuses
            for k in sorted(self._profiles)[:-16]:
                self._profiles.pop(k, None)
                self._starts.pop(k, None)
        return []

    def _on_motion_status(self, _name: str, s: MotionStatus, log_ns: int) -> list[Sample]:
        out = []
        if s.phase in ("rejected", "fault"):
            level = fm.LogLevel.Warning if s.phase == "rejected" else fm.LogLevel.Error
            out.append(self._log(log_ns, level, "mpc", f"command {s.cmd_id} {s.phase}: {s.reason}"))
        profile = self._profiles.get(s.cmd_id)
        start = self._starts.setdefault(s.cmd_id, log_ns) if profile is not None else log_ns
        t_s = (log_ns - start) / 1e9
        rate = profile.rate(t_s) if profile is not None else 0.0
        axis = profile.axis if profile is not None else "none"
        nav = self._nav
        body = {
            "timestamp": _stamp_json(log_ns),
            "cmd_id": s.cmd_id,
            "direction": profile.direction if profile else "",
            "velocity": profile.level if profile else "",
            "phase": s.phase,
            "profile_t_s": t_s,
            "surge_ref_mps": rate if axis == "surge" else 0.0,
            "yaw_rate_ref_radps": rate if axis == "yaw" else 0.0,
            "residual_speed_mps": s.residual_speed_mps,
            "energy_j": s.energy_j,
        }
        if nav is not None:
            body |= {
                "surge_mps": nav.velocity_body_mps[0],
                "sway_mps": nav.velocity_body_mps[1],
                "yaw_rate_radps": nav.angular_velocity_body_radps[2],
            }
        out.append(
            json_sample(self.topics.control, "uvla.ControlReference", _CONTROL_SCHEMA_BYTES, body, log_ns)
        )
        return out

    def _on_thrust(self, _name: str, t: ThrusterCmd, log_ns: int) -> list[Sample]:
        if self.allocation and len(t.forces_n) != len(self.allocation[0]):
            self.rejected += 1
            if self.rejected == 1:
                log.warning(
                    "thruster count differs from the vehicle file; no wrench",
                    extra={"forces": len(t.forces_n), "thrusters": len(self.allocation[0])},
                )
            return []
        force, torque = body_wrench_flu(self.allocation, t.forces_n)
        body = {
            "timestamp": _stamp_json(log_ns),
            "frame_id": self.base,
            "force": dict(zip("xyz", force, strict=True)),
            "torque": dict(zip("xyz", torque, strict=True)),
            "forces_n": list(t.forces_n),
            "source": t.source,
        }
        return [json_sample(self.topics.thrust, "uvla.Wrench", _WRENCH_SCHEMA_BYTES, body, log_ns)]


def build_view(config: FoxgloveViewConfig, vehicle_id: str) -> FoxgloveView:
    """A view with its vehicle file and scenario loaded (the one place here that reads files)."""
    from shared.scenario import ScenarioError, load_scenario
    from shared.vehicle import load_vehicle

    def lookup(name: str) -> Scenario | None:
        try:
            return load_scenario(name)
        except ScenarioError as e:
            log.warning("scenario not found; no scene drawn", extra={"scenario": name, "error": str(e)[:200]})
            return None

    allocation = load_vehicle(config.vehicle).allocation_matrix().tolist()
    pinned = load_scenario(config.scenario) if config.scenario else None
    return FoxgloveView(config, vehicle_id, allocation, lookup, pinned)
