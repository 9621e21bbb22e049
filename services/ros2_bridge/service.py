"""ROS 2 bridge: the vehicle on the ROS 2 graph, over DDS (Cyclone DDS, ROS 2's own middleware), with
no ROS installed.

Consumes `nav/state`, `camera/raw`, `camera/enhanced`, `thrusters/cmd`, `decision` and
`sim/clock`; produces the ROS 2 topics of `topics.py` (Odometry, CompressedImage raw and
enhanced, WrenchStamped, String with the decision's JSON, TFMessage on /tf and /tf_static,
Clock), with ROS 2's DDS naming (`rt/...`, `pkg::msg::dds_::Type_`) and its type hashes in the
user data, as rmw_cyclonedds does. Consumes `/{v}/mission` (std_msgs/String) from ROS 2 and
produces `mission` on the bus, so a ROS 2 node can start a mission. It never sits in the control
loop: it reads the bus like the recorder, and the only thing it writes to the bus is a mission.
"""

from __future__ import annotations

import functools
import logging
import threading
from collections.abc import Sequence
from typing import Any

from cyclonedds.core import Qos as DdsQos
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.pub import DataWriter
from cyclonedds.qos import Policy
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic as DdsTopic
from cyclonedds.util import duration
from prometheus_client import Counter

from services.ros2_bridge import topics as rt
from services.ros2_bridge.config import Ros2BridgeConfig
from services.ros2_bridge.convert import Ros2Converter
from shared import keys
from shared.bus import Bus, Inbox
from shared.clock import Clock
from shared.messages import MAX_MISSION_TEXT, Mission
from shared.runtime import run_service
from shared.vehicle import load_vehicle
from shared.wire import Message

log = logging.getLogger("uvla.ros2_bridge")

PUBLISHED = Counter("uvla_ros2_bridge_published_total", "Messages written to ROS 2 topics", ["topic"])
MISSIONS = Counter("uvla_ros2_bridge_missions_total", "Missions from ROS 2", ["outcome"])

INPUTS = (
    keys.NAV_STATE,
    keys.CAMERA_RAW,
    keys.CAMERA_ENHANCED,
    keys.THRUSTERS_CMD,
    keys.DECISION,
    keys.SIM_CLOCK,
)


@functools.cache
def type_hash(topic: rt.RosTopic) -> str:
    """RIHS01 type hash of the ROS 2 type (Jazzy's definitions), as rmw puts it in a DDS entity's user data."""
    from rosbags.typesys import Stores, get_typestore

    return str(get_typestore(Stores.ROS2_JAZZY).hash_rihs01(topic.ros_type))


def dds_qos(topic: rt.RosTopic) -> DdsQos:
    q = topic.qos
    return DdsQos(
        Policy.Reliability.Reliable(duration(seconds=1)) if q.reliable else Policy.Reliability.BestEffort,
        Policy.Durability.TransientLocal if q.transient_local else Policy.Durability.Volatile,
        Policy.History.KeepLast(q.depth),
        Policy.DataRepresentation(use_cdrv0_representation=True),  # plain CDR, as rmw_cyclonedds
        Policy.Userdata(f"typehash={type_hash(topic)};".encode()),
    )


class Ros2Bridge:
    def __init__(self, config: Ros2BridgeConfig, bus: Bus, clock: Clock) -> None:
        self.config = config
        self.bus = bus
        v = bus.vehicle_id
        self.convert = Ros2Converter(
            v, load_vehicle(config.vehicle).allocation_matrix().tolist(), config.mounts.mounts(v)
        )
        # A Domain with our XML must exist before the participant; else Cyclone reads $CYCLONEDDS_URI.
        self.domain = Domain(config.domain_id, config.cyclonedds_config) if config.cyclonedds_config else None
        self.participant = DomainParticipant(config.domain_id)
        self.writers: dict[str, DataWriter] = {}
        for t in rt.PUBLISHED:
            dt = DdsTopic(self.participant, t.dds_name(v), t.type, qos=dds_qos(t))
            self.writers[t.template] = DataWriter(self.participant, dt, qos=dds_qos(t))
        self.mission_reader: DataReader | None = None
        if config.accept_missions:
            mt = DdsTopic(self.participant, rt.MISSION.dds_name(v), rt.MISSION.type, qos=dds_qos(rt.MISSION))
            self.mission_reader = DataReader(self.participant, mt, qos=dds_qos(rt.MISSION))
        self.mission_pub = bus.publisher(keys.MISSION)
        self.next_mission_id = config.mission_id_start
        self.inboxes: list[Inbox[Any]] = [bus.subscribe(t, depth=config.queue_depth) for t in INPUTS]
        self.write(rt.TF_STATIC, self.convert.static_tf())  # transient local: late listeners get it too
        log.info(
            "bridging",
            extra={
                "domain_id": config.domain_id,
                "topics": [t.name(v) for t in rt.PUBLISHED],
                "mission_topic": rt.MISSION.name(v) if config.accept_missions else "",
            },
        )

    def write(self, topic: rt.RosTopic, msg: IdlStruct) -> None:
        self.writers[topic.template].write(msg)
        PUBLISHED.labels(topic.name(self.bus.vehicle_id)).inc()

    def handle(self, topic: keys.Topic[Any], msg: Message) -> None:
        for ros_topic, out in self.convert.feed(topic, msg):
            self.write(ros_topic, out)

    def take_missions(self) -> int:
        if self.mission_reader is None:
            return 0
        n = 0
        for sample in self.mission_reader.take(16):
            text = getattr(sample, "data", None)
            if not isinstance(text, str):
                continue  # an invalid-sample notice (a writer went away), not data
            n += 1
            text = text.strip()
            if not text or len(text.encode()) > MAX_MISSION_TEXT:
                MISSIONS.labels("rejected").inc()
                self.bus.reject(
                    rt.MISSION.name(self.bus.vehicle_id),
                    "bad_mission",
                    f"{len(text.encode())} bytes (1..{MAX_MISSION_TEXT})",
                )
                continue
            self.mission_pub.put(Mission(mission_id=self.next_mission_id, text=text))
            MISSIONS.labels("accepted").inc()
            log.info("mission from ROS 2", extra={"mission_id": self.next_mission_id, "text": text[:200]})
            self.next_mission_id += 1
        return n

    def step(self) -> int:
        n = 0
        for inbox in self.inboxes:
            while (msg := inbox.take()) is not None:
                self.handle(inbox.topic, msg)
                n += 1
        return n + self.take_missions()

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            if self.step() == 0:
                self.bus.wait_activity(0.05)  # also the polling period of the mission reader

    def close(self) -> None:
        log.info("stopped bridging", extra={"rejected": self.convert.rejected})


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("ros2_bridge", Ros2BridgeConfig, Ros2Bridge, argv)
