"""The project simulator (services.sim.Simulator) behind the test plant's interface (state/step)."""

from __future__ import annotations

import dataclasses

import numpy as np

from services.sim.simulator import Simulator
from shared.messages import NavState
from shared.scenario import load_scenario
from shared.vehicle import VehicleParams


class SimPlant:
    """Simulator in open water; `drag_scale` multiplies the true quadratic drag the MPC does not know."""

    def __init__(
        self,
        vehicle: VehicleParams,
        scenario: str = "open_water_target",
        drag_scale: float = 1.0,
        seed: int = 0,
    ) -> None:
        true = dataclasses.replace(
            vehicle, quadratic_damping=tuple(q * drag_scale for q in vehicle.quadratic_damping)
        )
        self.sim = Simulator(true)
        self.st = self.sim.reset(load_scenario(scenario), seed)
        self.quad = true.planar_damping()[1]
        self.max_force = 0.0
        self.min_force = 0.0

    def state(self) -> NavState:
        return self.st.nav_state(self.sim.time_ns)

    def step(self, forces: tuple[float, ...] | np.ndarray) -> NavState:
        f = np.asarray(forces, float)
        self.max_force = max(self.max_force, float(f.max()))
        self.min_force = min(self.min_force, float(f.min()))
        self.st = self.sim.step(f)
        return self.state()
