"""`sim.mode = "follow"`: the world follows a vehicle whose dynamics are elsewhere (no I/O of its own).

With a vehicle bridge (services/mavlink_bridge) the vehicle's dynamics belong to the autopilot
(the ArduSub emulator, or a real BlueROV2), and `nav/state` comes from the bridge. The simulator
then keeps only the world: it places the vehicle at each NavState's pose, counts contacts with the
scenario's objects, judges the episode (success, failure, time limit) and publishes
`sim/episode`. It publishes no `nav/state`: time is the vehicle's (the NavState stamps, on the
wall clock), so the controller and the thinkers run on the wall clock. The episode's time starts
with the mission, as in real time (`start_held_by`: until the thinker's release, the clock stands
at 0), and goes out on `sim/clock` with each followed state, so the link emulator can count the
scenario's surfacing windows from the mission's start (on a loaded machine the stack may take
20 s to start, longer than the first window). A VehicleStatus with `mission_aborted` (the bridge
gave up after a MAVLink link loss) fails the episode with that reason.
"""

from __future__ import annotations

import logging
import threading
from typing import TYPE_CHECKING

import numpy as np

from services.sim.dynamics import NU, POS, QUAT, euler_to_quat, quat_to_rot
from shared import keys
from shared.messages import NavState, SimClock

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
            log.info("following the vehicle", extra={"seq": nav.seq, "position_ned_m": nav.position_ned_m})
        if self.first_stamp_ns is None or self.svc.held:
            self.first_stamp_ns = nav.stamp_ns  # waiting for the mission: its time has not started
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
        self.svc.clock_pub.put(SimClock(stamp_ns=sim.time_ns, step=self.followed, paused=bool(self.svc.held)))
        for hit in hits:
            log.warning("collision", extra={"obstacle": hit, "total": sim.world.collisions})

    def poll(self) -> bool:
        """Handle the newest state and the vehicle's status; True if a state was followed."""
        svc = self.svc
        svc._take_other()  # decisions: mission_done + answer for identify missions
        svc._take_holds(svc.clock.now_ns())  # the thinker's release of the start hold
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
