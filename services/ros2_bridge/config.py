"""Configuration of the ROS 2 bridge."""

from __future__ import annotations

import dataclasses

from shared.config import ConfigError, ServiceConfig
from shared.transforms import SensorMounts


@dataclasses.dataclass(frozen=True, kw_only=True)
class Ros2BridgeConfig(ServiceConfig):
    domain_id: int = 0  # ROS_DOMAIN_ID of the ROS 2 graph to join
    # Cyclone DDS's own XML (inline or file://...); "" = Cyclone's default, or $CYCLONEDDS_URI as ROS 2 uses it.
    cyclonedds_config: str = ""
    vehicle: str = "bluerov2_heavy"  # vehicle file: its thruster allocation gives the thrust wrench
    mounts: SensorMounts = dataclasses.field(default_factory=SensorMounts)
    accept_missions: bool = True  # subscribe to /{v}/mission and hand what arrives to the vehicle
    mission_id_start: int = 100  # ids of missions from ROS 2 (the local runner uses 1, 2)
    queue_depth: int = 256  # queued inputs (decisions, thrust) kept before the oldest is dropped

    def __post_init__(self) -> None:
        if not 0 <= self.domain_id <= 232:
            raise ConfigError("domain_id: must be in [0, 232] (DDS's port mapping)")
        if self.mission_id_start < 0 or self.queue_depth < 1:
            raise ConfigError("mission_id_start >= 0, queue_depth >= 1")
