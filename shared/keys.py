"""Every key expression of the system, defined once and bound to its message type and delivery.

`{v}` is the vehicle id, always a whole chunk so `uvla/*/nav/**` works. Services never spell a
key by hand: they pass a `Topic` to the bus, which formats it with the configured vehicle id and
optional prefix (a namespace for tests or for several stacks on one router).
"""

from __future__ import annotations

import enum
import functools
import re
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import zenoh

from shared import messages as m
from shared.wire import Message

M = TypeVar("M", bound=Message)


class Delivery(enum.Enum):
    LATEST = "latest"  # state and sensors: only the newest sample matters (ring of one)
    QUEUED = "queued"  # commands, plans, events: every sample is processed in order


class Side(enum.Enum):
    VEHICLE = "vehicle"
    SHORE = "shore"


@dataclass(frozen=True)
class Topic(Generic[M]):
    template: str
    msg: type[M]
    delivery: Delivery
    side: Side = Side.VEHICLE
    doc: str = ""

    def key(self, vehicle: str, prefix: str = "") -> str:
        return format_key(self.template, vehicle, prefix)


@functools.cache
def format_key(template: str, vehicle: str, prefix: str = "") -> str:
    """Fill in `{v}` and the prefix; the result is validated as a canonical zenoh key."""
    if not vehicle or "/" in vehicle or any(c in vehicle for c in "*$?#@ "):
        raise ValueError(f"invalid vehicle id {vehicle!r}: one chunk, no wildcards")
    key = template.format(v=vehicle)
    if prefix:
        key = f"{prefix.strip('/')}/{key}"
    return str(zenoh.KeyExpr(key))  # raises on an invalid key expression


def any_vehicle_key(topic: Topic[Any], prefix: str = "") -> str:
    """The topic's key expression for every vehicle (`*` for `{v}`): one subscription serves a fleet."""
    key = topic.template.format(v="*")
    return str(zenoh.KeyExpr(f"{prefix.strip('/')}/{key}" if prefix else key))


def vehicle_of(topic: Topic[Any], key: str, prefix: str = "") -> str | None:
    """The vehicle id of a concrete key of `topic` under `prefix`; None if the key is not one of it."""
    head, _, tail = topic.template.partition("{v}")
    if prefix:
        head = f"{prefix.strip('/')}/{head}"
    if not (key.startswith(head) and key.endswith(tail)) or len(key) <= len(head) + len(tail):
        return None
    vehicle = key[len(head) : len(key) - len(tail)]
    return vehicle if "/" not in vehicle else None


L, Q = Delivery.LATEST, Delivery.QUEUED
V, S = Side.VEHICLE, Side.SHORE

NAV_STATE = Topic(
    "uvla/{v}/nav/state", m.NavState, L, doc="simulator or nav bridge -> MPC, cerebellum, camera"
)
SIM_CLOCK = Topic("uvla/{v}/sim/clock", m.SimClock, L, doc="simulator -> all")
SIM_EPISODE = Topic("uvla/{v}/sim/episode", m.Episode, Q, doc="simulator -> runner, recorder")
SIM_HOLD = Topic("uvla/{v}/sim/hold", m.ClockHold, Q, doc="a thinking participant -> simulator (lockstep)")
THRUSTERS_CMD = Topic("uvla/{v}/thrusters/cmd", m.ThrusterCmd, Q, doc="MPC -> simulator or actuators")
CAMERA_RAW = Topic("uvla/{v}/camera/raw", m.CameraFrame, L, doc="camera -> enhance")
CAMERA_ENHANCED = Topic("uvla/{v}/camera/enhanced", m.EnhancedFrame, L, doc="enhance -> cerebellum")
CAMERA_REQUEST = Topic(
    "uvla/{v}/camera/request", m.FrameRequest, Q, doc="cerebellum -> camera (lockstep, on demand)"
)
MOTION_CMD = Topic("uvla/{v}/motion/cmd", m.MotionCmd, Q, doc="cerebellum -> MPC")
MOTION_STATUS = Topic("uvla/{v}/motion/status", m.MotionStatus, Q, doc="MPC -> cerebellum")
DECISION = Topic("uvla/{v}/decision", m.Decision, Q, doc="cerebellum -> recorder")
LINK_STATE = Topic("uvla/{v}/link/state", m.LinkState, L, doc="link emulator -> all")
MISSION = Topic("uvla/{v}/mission", m.Mission, Q, doc="local runner -> cerebellum")
VEHICLE_STATUS = Topic(
    "uvla/{v}/vehicle/status", m.VehicleStatus, L, doc="vehicle bridge -> recorder, operator, cerebellum"
)
MISSION_STATUS = Topic("uvla/{v}/mission/status", m.MissionStatus, Q, doc="cerebellum -> runner, recorder")
SONAR_PING = Topic(
    "uvla/{v}/sonar/ping", m.SonarPing, Q, doc="sonar -> cerebellum (guard), sim (lockstep), recorder"
)
SONAR_IMAGE = Topic(
    "uvla/{v}/sonar/image", m.SonarImage, L, doc="sonar -> cerebellum (second image), recorder"
)
DIAG_PING = Topic("uvla/{v}/diag/ping", m.Ping, Q, doc="uvla ping -> diag")
DIAG_PONG = Topic("uvla/{v}/diag/pong", m.Pong, Q, doc="diag -> uvla ping")

# What crosses the link. The vehicle side publishes uplink/* and reads downlink/*; the shore side
# reads shore/{v}/uplink/* and publishes shore/{v}/downlink/*. Only the link emulator joins them.
UPLINK_PLAN_REQUEST = Topic("uvla/{v}/uplink/plan_request", m.PlanRequest, Q, doc="cerebellum -> link")
UPLINK_TELEMETRY = Topic("uvla/{v}/uplink/telemetry", m.Telemetry, L, doc="cerebellum -> link")
UPLINK_SONAR_SUMMARY = Topic("uvla/{v}/uplink/sonar_summary", m.SonarSummary, L, doc="cerebellum -> link")
DOWNLINK_PLAN = Topic("uvla/{v}/downlink/plan", m.Plan, Q, doc="link -> cerebellum")
DOWNLINK_MISSION = Topic("uvla/{v}/downlink/mission", m.Mission, Q, doc="link -> cerebellum")
SHORE_PLAN_REQUEST = Topic("uvla/shore/{v}/uplink/plan_request", m.PlanRequest, Q, S, doc="link -> gateway")
SHORE_TELEMETRY = Topic("uvla/shore/{v}/uplink/telemetry", m.Telemetry, L, S, doc="link -> shore")
SHORE_SONAR_SUMMARY = Topic("uvla/shore/{v}/uplink/sonar_summary", m.SonarSummary, L, S, doc="link -> shore")
SHORE_PLAN = Topic("uvla/shore/{v}/downlink/plan", m.Plan, Q, S, doc="gateway -> link")
SHORE_MISSION = Topic("uvla/shore/{v}/downlink/mission", m.Mission, Q, S, doc="operator/gateway -> link")
# The compact (packed) forms for a narrow link: the side that sends picks the form by `link/state`.
UPLINK_PLAN_REQUEST_COMPACT = Topic(
    "uvla/{v}/uplink/plan_request_compact", m.PlanRequestCompact, Q, doc="cerebellum -> link (narrow link)"
)
UPLINK_TELEMETRY_COMPACT = Topic(
    "uvla/{v}/uplink/telemetry_compact", m.TelemetryCompact, L, doc="cerebellum -> link (narrow link)"
)
DOWNLINK_PLAN_COMPACT = Topic("uvla/{v}/downlink/plan_compact", m.PlanCompact, Q, doc="link -> cerebellum")
SHORE_PLAN_REQUEST_COMPACT = Topic(
    "uvla/shore/{v}/uplink/plan_request_compact", m.PlanRequestCompact, Q, S, doc="link -> gateway"
)
SHORE_TELEMETRY_COMPACT = Topic(
    "uvla/shore/{v}/uplink/telemetry_compact", m.TelemetryCompact, L, S, doc="link -> shore"
)
SHORE_PLAN_COMPACT = Topic("uvla/shore/{v}/downlink/plan_compact", m.PlanCompact, Q, S, doc="gateway -> link")
# Shore only: the link as the shore side sees it, and every plan in full (prose, chain-of-thought)
# whatever form crossed, for the shore's recording and the report.
SHORE_LINK_STATE = Topic(
    "uvla/shore/{v}/link/state", m.LinkState, L, S, doc="link emulator -> gateway, shore"
)
SHORE_PLAN_RECORD = Topic(
    "uvla/shore/{v}/brain/plan", m.Plan, Q, S, doc="gateway -> recorder (never crosses)"
)

# Wildcards the link emulator subscribes to (raw bytes, forwarded byte-exact).
VEHICLE_UPLINK_WILDCARD = "uvla/{v}/uplink/**"
SHORE_DOWNLINK_WILDCARD = "uvla/shore/{v}/downlink/**"
# One vehicle's whole key spaces, its own and its shore side's (the recorder subscribes to both).
VEHICLE_WILDCARD = "uvla/{v}/**"
SHORE_WILDCARD = "uvla/shore/{v}/**"


@dataclass(frozen=True)
class Route:
    """One message kind crossing the link: from `src` on one side to `dst` on the other."""

    src: Topic[Message]
    dst: Topic[Message]
    direction: str  # "up" (vehicle -> shore) or "down"
    priority: int  # lower is sent first: commands and plans before telemetry


LINK_ROUTES: tuple[Route, ...] = (
    Route(UPLINK_PLAN_REQUEST, SHORE_PLAN_REQUEST, "up", 0),  # type: ignore[arg-type]
    Route(UPLINK_TELEMETRY, SHORE_TELEMETRY, "up", 1),  # type: ignore[arg-type]
    Route(UPLINK_SONAR_SUMMARY, SHORE_SONAR_SUMMARY, "up", 1),  # type: ignore[arg-type]
    Route(SHORE_PLAN, DOWNLINK_PLAN, "down", 0),  # type: ignore[arg-type]
    Route(SHORE_MISSION, DOWNLINK_MISSION, "down", 0),  # type: ignore[arg-type]
    Route(UPLINK_PLAN_REQUEST_COMPACT, SHORE_PLAN_REQUEST_COMPACT, "up", 0),  # type: ignore[arg-type]
    Route(UPLINK_TELEMETRY_COMPACT, SHORE_TELEMETRY_COMPACT, "up", 1),  # type: ignore[arg-type]
    Route(SHORE_PLAN_COMPACT, DOWNLINK_PLAN_COMPACT, "down", 0),  # type: ignore[arg-type]
)

# Liveliness: one token per running service; its disappearance means the service is gone.
HEALTH_TEMPLATE = "@uvla/health/{v}/{service}"
HEALTH_WILDCARD = "@uvla/health/**"


def health_key(vehicle: str, service: str, prefix: str = "") -> str:
    if not service or any(c in service for c in "/*$?#@ "):
        raise ValueError(f"invalid service name {service!r}")
    return format_key(HEALTH_TEMPLATE.replace("{service}", service), vehicle, prefix)


def health_wildcard(prefix: str = "") -> str:
    return str(zenoh.KeyExpr(f"{prefix.strip('/')}/{HEALTH_WILDCARD}" if prefix else HEALTH_WILDCARD))


def parse_health_key(key: str) -> tuple[str, str]:
    """'[prefix/]@uvla/health/<v>/<service>' -> (vehicle, service)."""
    parts = key.split("/")
    if "@uvla" not in parts:
        raise ValueError(f"not a health key: {key!r}")
    i = parts.index("@uvla")
    if len(parts) != i + 4 or parts[i + 1] != "health":
        raise ValueError(f"not a health key: {key!r}")
    return parts[i + 2], parts[i + 3]


ALL_TOPICS: tuple[Topic[Message], ...] = (  # type: ignore[assignment]
    NAV_STATE,
    SIM_CLOCK,
    SIM_EPISODE,
    SIM_HOLD,
    THRUSTERS_CMD,
    CAMERA_RAW,
    CAMERA_ENHANCED,
    MOTION_CMD,
    MOTION_STATUS,
    DECISION,
    LINK_STATE,
    MISSION,
    MISSION_STATUS,
    DIAG_PING,
    DIAG_PONG,
    VEHICLE_STATUS,
    SONAR_PING,
    SONAR_IMAGE,
    CAMERA_REQUEST,
    UPLINK_PLAN_REQUEST,
    UPLINK_TELEMETRY,
    UPLINK_SONAR_SUMMARY,
    DOWNLINK_PLAN,
    DOWNLINK_MISSION,
    SHORE_PLAN_REQUEST,
    SHORE_TELEMETRY,
    SHORE_SONAR_SUMMARY,
    SHORE_PLAN,
    SHORE_MISSION,
    UPLINK_PLAN_REQUEST_COMPACT,
    UPLINK_TELEMETRY_COMPACT,
    DOWNLINK_PLAN_COMPACT,
    SHORE_PLAN_REQUEST_COMPACT,
    SHORE_TELEMETRY_COMPACT,
    SHORE_PLAN_COMPACT,
    SHORE_LINK_STATE,
    SHORE_PLAN_RECORD,
)


def topics_for(msg: type[Message]) -> tuple[Topic[Message], ...]:
    return tuple(t for t in ALL_TOPICS if t.msg is msg)


@functools.cache
def _template_re(template: str) -> re.Pattern[str]:
    head, _, tail = template.partition("{v}")
    return re.compile(f"(?:^|/){re.escape(head)}[^/]+{re.escape(tail)}$")


@functools.cache
def topic_of(key: str) -> Topic[Message] | None:
    """The topic a concrete key is of, whatever its vehicle id and prefix ('/uvla/auv0/nav/state', a
    recording's channel name, is NAV_STATE); None if no topic's template matches."""
    found = [t for t in ALL_TOPICS if _template_re(t.template).search(key)]
    return max(found, key=lambda t: len(t.template)) if found else None
