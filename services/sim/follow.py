"""`sim.mode = "follow"`: the world follows a vehicle whose dynamics are elsewhere (no I/O of its own).

With a vehicle bridge (services/mavlink_bridge) the vehicle's dynamics belong to the autopilot
(the ArduSub emulator, or a real BlueROV2), and `nav/state` comes from the bridge. The simulator
then keeps only the world: it places the vehicle at each NavState's pose, counts contacts with the
scenario's objects, judges the episode (success, failure, time limit from the first state) and
publishes `sim/episode`. It publishes neither `nav/state` nor `sim/clock`: time is the vehicle's
(the NavState stamps, on the wall clock), so the other services run on the wall clock.
A VehicleStatus with `mission_aborted` (the bridge gave up after a MAVLink link loss) fails the
episode with that reason.
"""

from __future__ import annotations

import logging
import threading
from typing import TYPE_CHECKING

import numpy as np

from services.sim.dynamics import NU, POS, QUAT, euler_to_quat, quat_to_rot
from shared import keys
from shared.messages import NavState

if TYPE_CHECKING:
    from services.sim.service import SimService

log = logging.getLogger("uvla.sim.follow")


class Follower:
    """Drives a SimService's world from `nav/state` instead of integrating the dynamics."""

    def __init__(self, svc: SimService) -> None:
        self.svc = svc
        self.states = svc.bus.subscribe(keys.NAV_STATE)
        self.vehicle = svc.bus.subscribe(keys.VEHICLE_STATUS)
        self.first_stamp_ns: int | None = None
        self.last_seq = -1
        self.followed = 0
        self._prev_pos: np.ndarray | None = None

    def follow(self, nav: NavState) -> None:
        """Put the vehicle where the NavState says, count contacts, judge."""
        sim = self.svc.sim
        if self.first_stamp_ns is None:
            self.first_stamp_ns = nav.stamp_ns
            log.info("following the vehicle", extra={"seq": nav.seq, "position_ned_m": nav.position_ned_m})
        pos = np.asarray(nav.position_ned_m, dtype=float)
        sim.x[POS] = pos
        sim.x[QUAT] = euler_to_quat(*nav.euler_rad)
        sim.x[NU] = (*nav.velocity_body_mps, *nav.angular_velocity_body_radps)
        vel_ned = quat_to_rot(sim.x[QUAT]) @ np.asarray(nav.velocity_body_mps)
        sim.world.resolve(pos, vel_ned)  # counts contacts; the pose is the vehicle's, not corrected here
        hits = sim.world.take_events()
        if self._prev_pos is not None:
            sim.path_length_m += float(np.linalg.norm(pos - self._prev_pos))
        self._prev_pos = pos
        sim.time_ns = max(0, nav.stamp_ns - self.first_stamp_ns)
        sim.time_s = sim.time_ns / 1e9
        sim.step_index = self.followed
        sim.last_hits = hits
        sim.judge.update(pos, sim.world.collisions, hits, sim.time_s)
        self.followed += 1
        self.last_seq = nav.seq
        self.svc.state = sim.state()
        for hit in hits:
            log.warning("collision", extra={"obstacle": hit, "total": sim.world.collisions})

    def poll(self) -> bool:
        """Handle the newest state and the vehicle's status; True if a state was followed."""
        svc = self.svc
        svc._take_other()  # decisions: mission_done + answer for identify missions
        st = self.vehicle.take()
        if st is not None and st.mission_aborted and svc.sim.verdict.status == "running":
            svc.sim.fail(f"vehicle: {st.error or 'mission aborted by the bridge'}")
            svc._publish_episode(force=True)
        nav = self.states.take()
        if nav is None:
            if not svc.started:
                svc.started = True
                svc._publish_episode(force=True)
            return False
        if nav.seq == self.last_seq:
            return False
        self.follow(nav)
        svc.started = True
        svc._publish_episode()
        return True

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            if not self.poll():
                self.svc.bus.wait_activity(0.05)
