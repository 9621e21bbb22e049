"""The sonar's logic, free of I/O: the simulated device's ping schedule, pings as messages, the fan.

`SimulatedSonar` answers NavStates with the pings due by then. Its timing is the device's: ping n
is due at t0 + n * D in clock time (D = motor step + pulse + 2R/c, shared/ping360.py), and is taken
on the first state stamped at or after that; pose and speckle are those of that state and ping, so
a lockstep scan gives the same pings for the same seed whatever the scheduling (the simulator, with
`wait_for_sonar`, waits for each ping; SonarPing.next_ping_ns tells it when the next is due).

`FanPublisher` turns pings (simulated or from a real device) into `SonarImage`s every
`every_pings` pings, with `next_image_ns` from the same schedule when it is known.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from shared.frames import encode_image
from shared.messages import NavState, SonarImage, SonarPing
from shared.ping360 import PingSettings, ScanPattern, SonarMount, grad_to_rad, ping_duration_s
from shared.sonar_fan import FanAccumulator, FanGeometry
from shared.sonar_physics import SonarScene


@dataclasses.dataclass(frozen=True)
class Scan:
    """Everything a ping is made with: device settings, the angle sequence, the mount."""

    settings: PingSettings
    pattern: ScanPattern
    mount: SonarMount
    speed_of_sound_mps: float

    @property
    def duration_ns(self) -> int:
        return int(
            round(ping_duration_s(self.settings, self.pattern.step_grad, self.speed_of_sound_mps) * 1e9)
        )

    def message(
        self,
        *,
        seq: int,
        angle_grad: int,
        data: bytes,
        stamp_ns: int,
        nav: NavState | None,
        settings: PingSettings | None = None,
        next_ping_ns: int = 0,
        source: str = "",
    ) -> SonarPing:
        s = settings or self.settings
        return SonarPing(
            stamp_ns=stamp_ns,
            seq=seq,
            state_seq=nav.seq if nav is not None else -1,
            angle_grad=angle_grad,
            bearing_rad=self.mount.bearing_rad(angle_grad),
            step_grad=self.pattern.step_grad,
            gain=s.gain,
            transmit_duration_us=s.transmit_duration_us,
            sample_period_ticks=s.sample_period_ticks,
            transmit_frequency_khz=s.transmit_frequency_khz,
            range_m=s.bin_m(self.speed_of_sound_mps) * len(data),
            speed_of_sound_mps=self.speed_of_sound_mps,
            data=data,
            pose_valid=nav is not None,
            position_ned_m=nav.position_ned_m if nav is not None else (0.0, 0.0, 0.0),
            yaw_rad=nav.euler_rad[2] if nav is not None else 0.0,
            head_frd_m=self.mount.position_frd_m,
            next_ping_ns=next_ping_ns,
            source=source[:256],
        )


class SimulatedSonar:
    """A Ping360 in the scenario's world, pinging on the states it is given."""

    def __init__(self, scene: SonarScene, scan: Scan, seed: int, turbidity_ntu: float = -1.0) -> None:
        self.scene = scene
        self.scan = scan
        self.seed = seed
        self.turbidity_ntu = turbidity_ntu
        self.source = f"sim:{scene.scenario.name}"
        self.reset()

    def reset(self) -> None:
        self.t0_ns: int | None = None
        self.next_index = 0
        self.last_seq = -1
        self.last_batch: list[SonarPing] = []

    def due_ns(self, index: int) -> int:
        assert self.t0_ns is not None
        return self.t0_ns + index * self.scan.duration_ns

    def on_state(self, nav: NavState) -> list[SonarPing]:
        """The pings due by this state (often none; several when a ping is shorter than a step).

        A state seen before (the simulator re-sends the one it waits on) gets the same pings again;
        a simulator that starts over (a lower seq) starts the scan over."""
        if nav.seq == self.last_seq:
            return list(self.last_batch)
        if nav.seq < self.last_seq:
            self.reset()
        self.last_seq = nav.seq
        if self.t0_ns is None:
            self.t0_ns = nav.stamp_ns
        batch: list[SonarPing] = []
        while self.due_ns(self.next_index) <= nav.stamp_ns:
            batch.append(self._ping(self.next_index, nav))
            self.next_index += 1
        self.last_batch = batch
        return list(batch)

    def _ping(self, index: int, nav: NavState) -> SonarPing:
        scan = self.scan
        angle = scan.pattern.angle(index)
        data = self.scene.ping(
            nav.position_ned_m,
            nav.euler_rad,
            scan.mount.bearing_rad(angle),
            scan.settings,
            seed=self.seed,
            index=index,
            mount_frd_m=scan.mount.position_frd_m,
            turbidity_ntu=self.turbidity_ntu,
        )
        return scan.message(
            seq=index,
            angle_grad=angle,
            data=data.tobytes(),
            stamp_ns=nav.stamp_ns,
            nav=nav,
            next_ping_ns=self.due_ns(index + 1),
            source=self.source,
        )


class FanPublisher:
    """Pings in, a `SonarImage` out every `every_pings` pings (the picture at the newest ping)."""

    def __init__(
        self,
        geometry: FanGeometry,
        every_pings: int,
        max_age_s: float,
        jpeg_quality: int,
        schedule_ns: int = 0,
    ) -> None:
        self.geometry = geometry
        self.acc = FanAccumulator(geometry, max_age_s=max_age_s)
        self.every = every_pings
        self.quality = jpeg_quality
        self.schedule_ns = schedule_ns  # a ping's duration when the pings keep a schedule (simulated), else 0
        self.seq = 0
        self.description = geometry.describe()

    def add(self, ping: SonarPing) -> SonarImage | None:
        data = np.frombuffer(ping.data, dtype=np.uint8)
        yaw = ping.yaw_rad if ping.pose_valid else 0.0
        at = (ping.position_ned_m[0], ping.position_ned_m[1]) if ping.pose_valid else None
        self.acc.add(
            yaw + ping.bearing_rad, grad_to_rad(ping.step_grad), data, ping.range_m, ping.stamp_ns, at
        )
        if (self.acc.pings - 1) % self.every:
            return None  # a picture after the first ping, then every `every` pings
        img = self.acc.render(yaw, ping.stamp_ns, at)
        next_ns = 0
        if self.schedule_ns and ping.next_ping_ns:
            # The ping that completes the next picture is every - 1 pings after the next one.
            next_ns = ping.next_ping_ns + (self.every - 1) * self.schedule_ns
        msg = SonarImage(
            stamp_ns=ping.stamp_ns,
            seq=self.seq,
            ping_seq=ping.seq,
            state_seq=ping.state_seq,
            width=img.shape[1],
            height=img.shape[0],
            encoding="jpeg",
            data=encode_image(img, "jpeg", self.quality),
            range_m=self.geometry.range_m,
            half_sector_rad=min(self.geometry.half_sector_rad, 3.2),
            yaw_rad=math.remainder(yaw, 2 * math.pi),
            pings=self.acc.pings,
            next_image_ns=next_ns,
            description=self.description,
        )
        self.seq += 1
        return msg
