"""The vehicle shared by the simulator, the controller and any vehicle bridge: parameters, limits,
allocation, planar dynamics.

What is shared, exactly: the parameters (one vehicle file), the thrust limits (`ThrustLimits`:
the simulator enforces them on every command, a bridge to a real autopilot must do the same), the
actuation rule (`answers_current_state`: a command drives the vehicle only while it answers the
current state or the one before),
the allocation matrix B, and the planar model `planar_accel`, written against an array namespace
so the MPC builds its CasADi model from these lines (and the tests' small plant evaluates them
with numpy). The simulator does not call `planar_accel`: it integrates its own 6-DOF Fossen model
(services/sim/dynamics.py) from the same parameters, which reduces to `planar_accel` in the
horizontal plane (level, w = p = q = 0, CG at the origin) and adds what the MPC does not know
(heave, roll and pitch, currents, thruster lag). tests/sim/test_planar_agreement.py shows the
two agree there: derivatives to 1e-9, and the MPC's one-step prediction against the simulator's
step within the tolerances stated in that test.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

Vec3 = tuple[float, float, float]
Vec6 = tuple[float, float, float, float, float, float]


class VehicleError(ValueError):
    """A vehicle-parameter file is missing a field or has an invalid value."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class Thruster:
    position_m: Vec3
    direction: Vec3


# The actuation rule of ThrusterCmd (shared/messages.py), for every actuator path (the simulator,
# a vehicle bridge): acting from state k, use only a command answering k or k - 1.
MAX_COMMAND_LAG_STEPS = 1


def answers_current_state(state_seq: int, current_seq: int) -> bool:
    """True if a command answering `state_seq` may drive the vehicle from state `current_seq`."""
    return current_seq - MAX_COMMAND_LAG_STEPS <= state_seq <= current_seq


@dataclasses.dataclass(frozen=True)
class ThrustLimits:
    """Per-thruster force bounds (N) of a vehicle: every path to the actuators clips to these.

    The wire's +-1e4 N (ThrusterCmd) is only a sanity bound; these are the vehicle's. `clip` is
    bit for bit `np.clip(f, min_n, max_n)` and says how many forces it changed, so a caller can
    count and report commands outside the vehicle's envelope.
    """

    min_n: float
    max_n: float

    def clip(self, forces_n: Any) -> tuple[np.ndarray, int]:
        """(clipped forces, number of thrusters whose command was outside the limits). NaN stays NaN."""
        f = np.asarray(forces_n, dtype=float)
        out = np.minimum(np.maximum(f, self.min_n), self.max_n)
        return out, int(np.count_nonzero((f < self.min_n) | (f > self.max_n)))


@dataclasses.dataclass(frozen=True, kw_only=True)
class VehicleParams:
    """Fossen-model parameters; hydrodynamic coefficients as positive magnitudes."""

    name: str
    mass_kg: float
    volume_m3: float
    water_density_kgpm3: float
    gravity_mps2: float
    cog_m: Vec3
    cob_m: Vec3
    inertia_kgm2: Vec3
    added_mass: Vec6
    linear_damping: Vec6
    quadratic_damping: Vec6
    thrust_max_n: float
    thrust_min_n: float
    thruster_time_constant_s: float
    thrusters: tuple[Thruster, ...]

    @property
    def weight_n(self) -> float:
        return self.mass_kg * self.gravity_mps2

    @property
    def buoyancy_n(self) -> float:
        return self.water_density_kgpm3 * self.gravity_mps2 * self.volume_m3

    @property
    def n_thrusters(self) -> int:
        return len(self.thrusters)

    @property
    def thrust_limits(self) -> ThrustLimits:
        """The thrusters' force limits from the vehicle file (`thrust_min_n`, `thrust_max_n`)."""
        return ThrustLimits(self.thrust_min_n, self.thrust_max_n)

    def allocation_matrix(self) -> np.ndarray:
        """B (6 x n): wrench tau = B f for per-thruster forces f (columns [d; r x d])."""
        cols = []
        for t in self.thrusters:
            d = np.asarray(t.direction, dtype=float)
            r = np.asarray(t.position_m, dtype=float)
            cols.append(np.concatenate([d, np.cross(r, d)]))
        return np.array(cols).T

    def planar_mass(self) -> Vec3:
        """(m11, m22, m33) = (m + X_u', m + Y_v', I_z + N_r')."""
        a = self.added_mass
        return (self.mass_kg + a[0], self.mass_kg + a[1], self.inertia_kgm2[2] + a[5])

    def planar_damping(self) -> tuple[Vec3, Vec3]:
        """((X_u, Y_v, N_r), (X_u|u|, Y_v|v|, N_r|r|)) linear and quadratic, surge/sway/yaw."""
        lin, quad = self.linear_damping, self.quadratic_damping
        return (lin[0], lin[1], lin[5]), (quad[0], quad[1], quad[5])


def _vec(d: dict[str, Any], key: str, n: int) -> tuple[float, ...]:
    try:
        v = tuple(float(x) for x in d[key])
    except KeyError:
        raise VehicleError(f"missing field {key}") from None
    except (TypeError, ValueError):
        raise VehicleError(f"{key}: expected {n} numbers") from None
    if len(v) != n or not all(math.isfinite(x) for x in v):
        raise VehicleError(f"{key}: expected {n} finite numbers, got {d[key]!r}")
    return v


def _num(d: dict[str, Any], key: str, positive: bool = True) -> float:
    try:
        v = float(d[key])
    except KeyError:
        raise VehicleError(f"missing field {key}") from None
    except (TypeError, ValueError):
        raise VehicleError(f"{key}: expected a number, got {d[key]!r}") from None
    if not math.isfinite(v) or (positive and v <= 0):
        raise VehicleError(f"{key}: must be a finite{' positive' if positive else ''} number, got {v!r}")
    return v


def parse_vehicle(data: dict[str, Any]) -> VehicleParams:
    known = {f.name for f in dataclasses.fields(VehicleParams)} | {"thruster"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise VehicleError(f"unknown field {unknown[0]}")
    thrusters = []
    for i, t in enumerate(data.get("thruster", [])):
        pos = _vec(t, "position_m", 3)
        d = np.asarray(_vec(t, "direction", 3))
        if abs(np.linalg.norm(d) - 1.0) > 1e-3:
            raise VehicleError(f"thruster[{i}].direction must be a unit vector")
        thrusters.append(Thruster(position_m=pos, direction=tuple(d.tolist())))  # type: ignore[arg-type]
    if not thrusters:
        raise VehicleError("at least one [[thruster]] is required")
    p = VehicleParams(
        name=str(data.get("name", "vehicle")),
        mass_kg=_num(data, "mass_kg"),
        volume_m3=_num(data, "volume_m3"),
        water_density_kgpm3=_num(data, "water_density_kgpm3"),
        gravity_mps2=_num(data, "gravity_mps2"),
        cog_m=_vec(data, "cog_m", 3),  # type: ignore[arg-type]
        cob_m=_vec(data, "cob_m", 3),  # type: ignore[arg-type]
        inertia_kgm2=_vec(data, "inertia_kgm2", 3),  # type: ignore[arg-type]
        added_mass=_vec(data, "added_mass", 6),  # type: ignore[arg-type]
        linear_damping=_vec(data, "linear_damping", 6),  # type: ignore[arg-type]
        quadratic_damping=_vec(data, "quadratic_damping", 6),  # type: ignore[arg-type]
        thrust_max_n=_num(data, "thrust_max_n"),
        thrust_min_n=_num(data, "thrust_min_n", positive=False),
        thruster_time_constant_s=_num(data, "thruster_time_constant_s", positive=False),
        thrusters=tuple(thrusters),
    )
    if p.thrust_min_n >= 0 or p.thrust_max_n <= 0:
        raise VehicleError("thrust_min_n must be < 0 < thrust_max_n")
    if any(x < 0 for x in p.linear_damping + p.quadratic_damping + p.added_mass):
        raise VehicleError("damping and added mass are positive magnitudes")
    return p


def load_vehicle(name_or_path: str = "bluerov2_heavy") -> VehicleParams:
    """A vehicle by built-in name (shared/vehicles/<name>.toml) or by path to a TOML file."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        try:
            text = path.read_text()
        except OSError as e:
            raise VehicleError(f"cannot read vehicle file {path}: {e.strerror}") from None
    else:
        res = resources.files("shared") / "vehicles" / f"{name_or_path}.toml"
        if not res.is_file():
            raise VehicleError(f"unknown vehicle {name_or_path!r}")
        text = res.read_text()
    try:
        return parse_vehicle(tomllib.loads(text))
    except tomllib.TOMLDecodeError as e:
        raise VehicleError(f"vehicle file {name_or_path}: {e}") from None


def planar_accel(
    u: Any,
    v: Any,
    r: Any,
    fx: Any,
    fy: Any,
    mz: Any,
    mass: Vec3,
    lin: Vec3,
    quad: Any,
    abs_fn: Callable[[Any], Any] = abs,
) -> tuple[Any, Any, Any]:
    """Surge/sway/yaw accelerations of the 3-DOF Fossen model (Munk moment included).

    m11 u' = X + m22 v r - (X_u + X_u|u| |u|) u
    m22 v' = Y - m11 u r - (Y_v + Y_v|v| |v|) v
    m33 r' = N - (m22 - m11) u v - (N_r + N_r|r| |r|) r
    Works on floats, numpy arrays and CasADi symbols alike (pass a smooth abs for CasADi).
    """
    m11, m22, m33 = mass
    du = (fx + m22 * v * r - (lin[0] + quad[0] * abs_fn(u)) * u) / m11
    dv = (fy - m11 * u * r - (lin[1] + quad[1] * abs_fn(v)) * v) / m22
    dr = (mz - (m22 - m11) * u * v - (lin[2] + quad[2] * abs_fn(r)) * r) / m33
    return du, dv, dr
