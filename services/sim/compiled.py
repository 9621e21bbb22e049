"""The simulator's control step compiled with numba: autopilot, RK4 substeps, collisions, in one call.

The same equations, in the same order, as the reference path (`Dynamics.deriv`, `Dynamics.rk4`,
`Simulator.autopilot_forces`, `CollisionWorld.resolve`), written as loops over floats so that LLVM
compiles them (no fast-math: IEEE operations one by one; the kernels are in `_kernels.py`). The only
differences are the small dot and matrix-vector products, which numpy hands to BLAS (whose kernels
may sum in another order): a trajectory agrees with the reference path to about 1e-13 m over a
60 s episode with collisions (tests/sim/test_compiled.py holds it to the 1e-9 m bar), and each path
is bit-identical run to run.

Built into numba's cache at install (`make setup` runs `python -m services.sim.compiled`) or at first
use (`NUMBA_CACHE_DIR`, default ~/.cache/uvla/numba; never in the repository): a build takes
seconds, a cached load a fraction of one. `UVLA_SIM_COMPILED=0`, numba missing or a failed build
fall back to the reference path; `load()` logs which path runs.
"""

from __future__ import annotations

import logging
import math
import os
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from services.sim.simulator import Simulator

log = logging.getLogger("uvla.sim")

# Obstacle rows: kind, ax, ay, bx, by, half (radius or half thickness), top, bottom, z (buoy), radius (buoy).
# (The kind codes and TANK/FLOOR ids are repeated in _kernels.py, which must not import this module.)
PILLAR, BUOY, SEGMENT = 0.0, 1.0, 2.0
N_COLS = 10
TANK, FLOOR = 0, 1  # obstacle ids; objects follow from 2
_kernel: Any = None
_tried = False
_lock = threading.Lock()


def _cache_dir() -> Path:
    return Path(os.environ.get("NUMBA_CACHE_DIR") or Path.home() / ".cache" / "uvla" / "numba")


def _build() -> Any:
    os.environ.setdefault("NUMBA_CACHE_DIR", str(_cache_dir()))
    from services.sim import _kernels  # noqa: PLC0415 - optional: numba is imported only here

    return _kernels.step


def load() -> Any:
    """The compiled step kernel, or None (and a log line saying which path runs). Waits for a load in progress."""
    global _kernel, _tried
    with _lock:
        if _tried:
            return _kernel
        _tried = True
        if os.environ.get("UVLA_SIM_COMPILED", "1") == "0":
            log.info("physics step: reference (numpy) path", extra={"why": "UVLA_SIM_COMPILED=0"})
            return None
        try:
            _kernel = _build()
        except Exception as e:  # numba missing or a build failure: the reference path still works
            log.warning(
                "physics step: reference (numpy) path", extra={"why": f"{type(e).__name__}: {e}"[:300]}
            )
            _kernel = None
        else:
            log.info("physics step: compiled (numba)", extra={"cache": os.environ.get("NUMBA_CACHE_DIR", "")})
        return _kernel


def load_in_background() -> None:
    """Start loading the kernel (numba's import and cache: most of a second) while the service starts."""
    if not _tried:
        threading.Thread(target=load, daemon=True, name="sim-kernel-load").start()


class CompiledStep:
    """One simulator's parameters as arrays for the kernel, and its collision state (ids, not names)."""

    def __init__(self, kernel: Any, sim: Simulator) -> None:
        from services.sim import simulator as simmod  # noqa: PLC0415 - the gains live there

        self.kernel = kernel
        d = sim.dyn
        self.prm = np.array(
            [
                d.m,
                *d._rg,
                *(a for row in d._ib_rows for a in row),
                *d._added,
                *d._dl,
                *d._dq,
                d.W,
                d.Bu,
                *d._rb,
                d.tau_thr_s,
            ],
            dtype=float,
        )
        self.m_inv = np.ascontiguousarray(d.M_inv, dtype=float)
        self.b = np.ascontiguousarray(d.B, dtype=float)
        self.lo, self.hi = float(d.f_min), float(d.f_max)
        self.vert = np.asarray(sim.vertical, dtype=np.int64)
        nv = len(self.vert)
        self.bv_pinv = np.ascontiguousarray(sim._bv_pinv if sim._bv_pinv is not None else np.zeros((nv, 3)))
        self.gains = (simmod.KP_DEPTH_NPM, simmod.KD_DEPTH_NSPM, simmod.KP_ATT_NMPRAD, simmod.KD_ATT_NMSPRAD)
        self.rad, self.hh = sim.radius_m, sim.half_height_m
        self.last_cmd = np.zeros(d.n)
        self.xdot = np.zeros(len(sim.x) if hasattr(sim, "x") else 13 + d.n)
        self.hits = np.zeros(64, np.int64)

    def reset(self, sim: Simulator) -> None:
        sc = sim.scenario
        assert sc is not None
        t = sc.tank
        self.tank = np.array(
            [1.0 if t.open_water else 0.0, t.x_min_m, t.x_max_m, t.y_min_m, t.y_max_m, t.floor_depth_m]
        )
        rows = []
        floor = t.floor_depth_m
        for o in sc.objects:
            if o.kind == "board" and o.height_m > 0:
                top, bottom = o.z_m - o.height_m / 2, o.z_m + o.height_m / 2
            else:
                top, bottom = (floor - o.height_m if o.height_m > 0 else 0.0), floor
            px, py = o.position_m
            if o.kind == "pillar":
                rows.append([PILLAR, px, py, 0.0, 0.0, o.radius_m, top, bottom, 0.0, 0.0])
            elif o.kind == "buoy":
                rows.append([BUOY, px, py, 0.0, 0.0, 0.0, top, bottom, o.z_m, o.radius_m])
            else:
                if o.kind == "board":
                    hx, hy = -math.sin(o.facing_rad), math.cos(o.facing_rad)
                    a = (px - hx * o.width_m / 2, py - hy * o.width_m / 2)
                    b = (px + hx * o.width_m / 2, py + hy * o.width_m / 2)
                else:
                    assert o.end_m is not None
                    a, b = o.position_m, o.end_m
                rows.append([SEGMENT, a[0], a[1], b[0], b[1], o.thickness_m / 2, top, bottom, 0.0, 0.0])
        self.obs = np.array(rows, dtype=float).reshape(-1, N_COLS)
        self.names = ["tank", "floor", *(o.id for o in sc.objects)]
        self.in_contact = np.zeros(len(self.names), dtype=np.bool_)
        self.ap = np.array([1.0 if sim.autopilot else 0.0, sim.depth_ref_m, *self.gains, self.rad, self.hh])
        self.xdot = np.zeros(len(sim.x))

    def step(self, sim: Simulator, f_cmd: np.ndarray, current: np.ndarray, dt_s: float, n_sub: int) -> float:
        """Advance sim.x in place; the world's counters and events as the reference path keeps them."""
        self.ap[1] = sim.depth_ref_m
        n_hits, moved = self.kernel(
            sim.x,
            f_cmd,
            current,
            dt_s,
            n_sub,
            self.prm,
            self.m_inv,
            self.b,
            self.lo,
            self.hi,
            self.ap,
            self.bv_pinv,
            self.vert,
            self.obs,
            self.tank,
            self.in_contact,
            self.hits,
            self.last_cmd,
            self.xdot,
        )
        w = sim.world
        if n_hits:
            names = [self.names[int(k)] for k in self.hits[: min(n_hits, len(self.hits))]]
            w.collisions += n_hits
            w.events.extend(names)
        if n_hits or w.in_contact:
            w.in_contact = {self.names[k] for k in np.flatnonzero(self.in_contact)}
        return float(moved)


def main() -> int:  # python -m services.sim.compiled: build the cache now (make setup), say which path runs
    import sys  # noqa: PLC0415

    logging.basicConfig(stream=sys.stdout, level=logging.INFO, format="%(message)s")
    from services.sim.simulator import Simulator  # noqa: PLC0415
    from shared.scenario import load_scenario  # noqa: PLC0415
    from shared.vehicle import load_vehicle  # noqa: PLC0415

    sim = Simulator(load_vehicle("bluerov2_heavy"))
    sim.reset(load_scenario("case_study"))
    sim.step(np.zeros(sim.dyn.n))  # compiles (or loads) every specialisation a run uses
    print(f"physics step: {'compiled' if sim.compiled else 'reference'}; cache {_cache_dir()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
