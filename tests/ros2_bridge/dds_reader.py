"""A ROS 2 listener in its own process, with the same middleware (Cyclone DDS) and CDR types, QoS
as a ROS 2 tool's defaults: reads the bridge's topics for a while, publishes one mission once the
bridge's mission reader is matched, prints what it read as one JSON object.

    python -m tests.ros2_bridge.dds_reader DOMAIN VEHICLE SECONDS MISSION_TEXT
"""

from __future__ import annotations

import json
import sys
import time

from cyclonedds.core import Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.qos import Policy
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from services.ros2_bridge import idl
from services.ros2_bridge import topics as rt


def qos(reliable: bool, transient_local: bool, depth: int) -> Qos:
    return Qos(
        Policy.Reliability.Reliable(duration(seconds=1)) if reliable else Policy.Reliability.BestEffort,
        Policy.Durability.TransientLocal if transient_local else Policy.Durability.Volatile,
        Policy.History.KeepLast(depth),
    )


def stamp(h: idl.Header) -> int:
    return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec


def vec(v: idl.Vector3 | idl.Point) -> list[float]:
    return [v.x, v.y, v.z]


def main() -> int:
    domain, vehicle, seconds, mission = int(sys.argv[1]), sys.argv[2], float(sys.argv[3]), sys.argv[4]
    dp = DomainParticipant(domain)
    readers = {}
    # As a ROS 2 tool subscribes: RELIABLE by default; tf_static TRANSIENT_LOCAL; a sensor tool BEST_EFFORT.
    for t, q in (
        (rt.ODOM, qos(True, False, 50)),
        (rt.IMAGE_RAW, qos(False, False, 10)),
        (rt.IMAGE_ENHANCED, qos(True, False, 10)),
        (rt.THRUST, qos(True, False, 50)),
        (rt.DECISION, qos(True, False, 50)),
        (rt.TF, qos(True, False, 100)),
        (rt.TF_STATIC, qos(True, True, 1)),
        (rt.CLOCK, qos(False, False, 1)),
    ):
        readers[t.template] = (t, DataReader(dp, Topic(dp, t.dds_name(vehicle), t.type, qos=q), qos=q))
    mission_writer = DataWriter(
        dp, Topic(dp, rt.MISSION.dds_name(vehicle), idl.String), qos=qos(True, False, 10)
    )
    out: dict[str, list] = {t.template: [] for t, _ in readers.values()}
    sent = False
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if not sent and mission_writer.get_matched_subscriptions():
            mission_writer.write(idl.String(data="   "))  # an empty mission: the bridge must refuse it
            mission_writer.write(idl.String(data=mission))
            sent = True
        for key, (_t, reader) in readers.items():
            for m in reader.take(64):
                if isinstance(m, idl.Odometry):
                    p = m.pose.pose
                    out[key].append(
                        {
                            "stamp": stamp(m.header),
                            "frame": m.header.frame_id,
                            "child": m.child_frame_id,
                            "position": vec(p.position),
                            "orientation": [
                                p.orientation.x,
                                p.orientation.y,
                                p.orientation.z,
                                p.orientation.w,
                            ],
                            "linear": vec(m.twist.twist.linear),
                            "angular": vec(m.twist.twist.angular),
                        }
                    )
                elif isinstance(m, idl.CompressedImage):
                    out[key].append(
                        {
                            "stamp": stamp(m.header),
                            "frame": m.header.frame_id,
                            "format": m.format,
                            "data": bytes(m.data).hex(),
                        }
                    )
                elif isinstance(m, idl.WrenchStamped):
                    out[key].append(
                        {
                            "stamp": stamp(m.header),
                            "frame": m.header.frame_id,
                            "force": vec(m.wrench.force),
                            "torque": vec(m.wrench.torque),
                        }
                    )
                elif isinstance(m, idl.String):
                    out[key].append(json.loads(m.data))
                elif isinstance(m, idl.TFMessage):
                    out[key].append(
                        [
                            {
                                "parent": x.header.frame_id,
                                "child": x.child_frame_id,
                                "stamp": stamp(x.header),
                                "translation": vec(x.transform.translation),
                            }
                            for x in m.transforms
                        ]
                    )
                elif isinstance(m, idl.Clock):
                    out[key].append(m.clock.sec * 1_000_000_000 + m.clock.nanosec)
        done = (
            sent
            and all(len(v) >= 3 for k, v in out.items() if k != rt.TF_STATIC.template)
            and out[rt.TF_STATIC.template]
        )
        if done:
            break
        time.sleep(0.02)
    print(json.dumps({"mission_sent": sent, "topics": out}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
