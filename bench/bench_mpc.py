"""MPC benchmark: solve time (chosen SQP-RTI vs Opti + IPOPT, same problem, same run), tracking per
command (MPC vs PID), braking residual, drag-estimate convergence, all against services.sim.Simulator.

`python -m bench.run mpc` records the figures; `python -m bench.bench_mpc --plots DIR` also
writes v(t) against v_ref(t) PNGs for the three velocity levels and prints the per-command table.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import median, percentile, record
from services.mpc.controller import ControllerSettings, MotionController
from services.sim.simulator import Simulator
from shared.messages import MotionCmd, NavState
from shared.motion import make_profile
from shared.scenario import load_scenario
from shared.vehicle import VehicleParams, load_vehicle

MOTIONS = [(d, v) for d in ("forward", "backward", "left", "right") for v in ("low", "medium", "high")]
# `hold` has no velocity level: its three rows are station keeping against a cross current of this strength
HOLD_CURRENT_MPS = {"low": 0.05, "medium": 0.1, "high": 0.2}


class SimLoop:
    """services.sim.Simulator in open water, stepped by a MotionController."""

    def __init__(
        self, vehicle: VehicleParams, drag_scale: float = 1.0, current_east_mps: float = 0.0
    ) -> None:
        true = dataclasses.replace(
            vehicle, quadratic_damping=tuple(q * drag_scale for q in vehicle.quadratic_damping)
        )
        sc = load_scenario("open_water_target")
        water = dataclasses.replace(
            sc.water, current_mps=(0.0, current_east_mps, 0.0), gauss_markov_sigma_mps=0.0
        )
        self.sim = Simulator(true)
        self.st = self.sim.reset(dataclasses.replace(sc, water=water), 0)
        self.true_quad = true.planar_damping()[1]

    def nav(self) -> NavState:
        return self.st.nav_state(self.sim.time_ns)

    def run(self, ctrl: MotionController, cmd: MotionCmd, max_steps: int = 400) -> dict[str, Any]:
        start = self.nav()
        ctrl.command(cmd)
        rows: dict[str, list[Any]] = {
            "t": [],
            "u": [],
            "r": [],
            "ref": [],
            "f": [],
            "phase": [],
            "solve": [],
            "cpu": [],
            "pos": [],
        }
        out = None
        for _ in range(max_steps):
            nav = self.nav()
            out = ctrl.step(nav)
            rows["t"].append((nav.stamp_ns - start.stamp_ns) / 1e9)
            rows["u"].append(nav.velocity_body_mps[0])
            rows["r"].append(nav.angular_velocity_body_radps[2])
            rows["ref"].append(out.ref_rate)
            rows["f"].append(out.forces_n)
            rows["phase"].append(out.phase)
            rows["pos"].append(nav.position_ned_m[:2])
            if out.solve_s > 0:
                rows["solve"].append(out.solve_s)
                rows["cpu"].append(out.solve_cpu_s)
            self.st = self.sim.step(np.asarray(out.forces_n))
            if out.done:
                break
        end = self.nav()
        assert out is not None
        c, s = math.cos(start.euler_rad[2]), math.sin(start.euler_rad[2])
        dx, dy = (
            end.position_ned_m[0] - start.position_ned_m[0],
            end.position_ned_m[1] - start.position_ned_m[1],
        )
        rows["distance_m"] = c * dx + s * dy
        rows["angle_rad"] = (end.euler_rad[2] - start.euler_rad[2] + math.pi) % (2 * math.pi) - math.pi
        rows["drift_m"] = math.hypot(dx, dy)
        rows["out"] = out
        rows["end"] = end
        return rows


def command_metrics(direction: str, level: str, tr: dict[str, Any]) -> dict[str, float]:
    prof = make_profile(direction, level)  # type: ignore[arg-type]
    out = tr["out"]
    f = np.array(tr["f"])
    m: dict[str, float] = {
        "rms": out.tracking_error,
        "residual_mps": out.residual_speed_mps,
        "residual_radps": out.residual_yaw_rate_radps,
        "f_max_n": float(f.max()),
        "f_min_n": float(f.min()),
        "energy_j": out.energy_j,
        "steps": float(len(tr["t"])),
        "done": float(out.done and not out.reason),
    }
    braking = [t for t, p in zip(tr["t"], tr["phase"], strict=True) if t >= 1.0 - 1e-9]
    # braking time: from the end of the 1 s cycle to the state that met the stop thresholds
    m["settle_s"] = (braking[-1] - 1.0) if braking and out.done and prof.axis != "none" else float("nan")
    if prof.axis == "surge":
        rate = np.array(tr["u"]) * np.sign(prof.peak)
        m["overshoot_pct"] = max(0.0, (rate.max() / abs(prof.peak) - 1.0) * 100.0)
        m["travel_err_pct"] = (tr["distance_m"] / prof.total_travel - 1.0) * 100.0
    elif prof.axis == "yaw":
        rate = np.array(tr["r"]) * np.sign(prof.peak)
        m["overshoot_pct"] = max(0.0, (rate.max() / abs(prof.peak) - 1.0) * 100.0)
        m["travel_err_pct"] = (tr["angle_rad"] / prof.total_travel - 1.0) * 100.0
    else:
        m["overshoot_pct"] = 0.0
        m["travel_err_pct"] = float("nan")
        m["drift_m"] = tr["drift_m"]
    return m


def run_suite(
    vehicle: VehicleParams, settings: ControllerSettings
) -> tuple[dict[str, dict[str, float]], list[float], list[float], dict[str, Any]]:
    """All 15 commands, each from rest in a fresh world; returns metrics, solve wall and CPU times, traces."""
    metrics: dict[str, dict[str, float]] = {}
    solves: list[float] = []
    cpus: list[float] = []
    traces: dict[str, Any] = {}
    for direction, level in [*MOTIONS, *(("hold", lv) for lv in HOLD_CURRENT_MPS)]:
        current = HOLD_CURRENT_MPS[level] if direction == "hold" else 0.0
        loop = SimLoop(vehicle, current_east_mps=current)
        ctrl = MotionController(vehicle, settings)
        if direction == "hold":
            # let the current build up drift speed first, so holding has something to fight
            for _ in range(25):
                loop.st = loop.sim.step(np.zeros(vehicle.n_thrusters))
        tr = loop.run(ctrl, MotionCmd(cmd_id=1, direction=direction, velocity=level))  # type: ignore[arg-type]
        if direction == "hold":  # and 3 s more station keeping after the 1 s command
            for _ in range(150):
                out = ctrl.step(loop.nav())
                loop.st = loop.sim.step(np.asarray(out.forces_n))
            tr["drift_m"] = max(
                tr["drift_m"], math.hypot(*(np.array(loop.nav().position_ned_m[:2]) - np.array(tr["pos"][0])))
            )
        metrics[f"{direction}_{level}"] = command_metrics(direction, level, tr)
        solves += tr["solve"][3:]  # the first calls of a fresh solver are not steady state
        cpus += tr["cpu"][3:]
        traces[f"{direction}_{level}"] = tr
    return metrics, solves, cpus, traces


def drag_case(vehicle: VehicleParams, factor: float, estimate: bool) -> tuple[float, float]:
    """Five alternating forward/backward medium commands; (estimate error %, mean RMS of the last four)."""
    loop = SimLoop(vehicle, drag_scale=factor)
    ctrl = MotionController(vehicle, ControllerSettings(drag_estimation=estimate))
    errs = []
    for i in range(5):
        tr = loop.run(
            ctrl, MotionCmd(cmd_id=i, direction="forward" if i % 2 == 0 else "backward", velocity="medium")
        )
        errs.append(tr["out"].tracking_error)
    err_pct = abs(ctrl.drag.estimate[0] / loop.true_quad[0] - 1.0) * 100.0
    return err_pct, float(np.mean(errs[1:]))


def table(mpc: dict[str, dict[str, float]], pid: dict[str, dict[str, float]]) -> str:
    head = (
        "| command | MPC RMS | PID RMS | MPC overshoot % | MPC travel err % | PID travel err % | MPC settle s | "
        "MPC residual | f range N | MPC energy J |"
    )
    lines = [head, "|" + "---|" * 10]
    for k, m in mpc.items():
        p = pid[k]
        unit = "m/s" if k.split("_")[0] in ("forward", "backward") else ("rad" if "hold" not in k else "m")
        resid = f"{m['residual_mps']:.4f} m/s, {m['residual_radps']:.4f} rad/s"
        travel = (
            f"{m['travel_err_pct']:+.1f}"
            if not math.isnan(m["travel_err_pct"])
            else f"drift {m['drift_m']:.3f} m"
        )
        ptravel = (
            f"{p['travel_err_pct']:+.1f}"
            if not math.isnan(p["travel_err_pct"])
            else f"drift {p['drift_m']:.3f} m"
        )
        lines.append(
            f"| {k} | {m['rms']:.4f} {unit} | {p['rms']:.4f} | {m['overshoot_pct']:.1f} | {travel} | {ptravel} | "
            f"{m['settle_s']:.2f} | {resid} | [{m['f_min_n']:.1f}, {m['f_max_n']:.1f}] | {m['energy_j']:.1f} |"
        )
    return "\n".join(lines)


def plots(traces_mpc: dict[str, Any], traces_pid: dict[str, Any], out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for axis, name, key in (("surge", "forward", "u"), ("yaw", "right", "r")):
        fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), sharey=False)
        for ax, level in zip(axes, ("low", "medium", "high"), strict=True):
            tm, tp = traces_mpc[f"{name}_{level}"], traces_pid[f"{name}_{level}"]
            ax.plot(tm["t"], tm["ref"], "k--", label="reference")
            ax.plot(tm["t"], tm[key], label="MPC")
            ax.plot(tp["t"], tp[key], label="PID", alpha=0.8)
            ax.axvline(1.0, color="grey", lw=0.5)
            ax.set_title(f"{name} {level}")
            ax.set_xlabel("t [s]")
            ax.set_ylabel("u [m/s]" if axis == "surge" else "r [rad/s]")
            ax.grid(alpha=0.3)
        axes[0].legend()
        fig.tight_layout()
        path = out_dir / f"mpc_{name}_levels.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="bench_mpc")
    ap.add_argument("--plots", type=Path, default=None, help="write v(t) vs v_ref(t) PNGs into this folder")
    ap.add_argument("--table", action="store_true", help="print the per-command markdown table")
    args = ap.parse_args(argv or [])
    vehicle = load_vehicle()

    mpc, solves_rti, cpu_rti, traces_mpc = run_suite(vehicle, ControllerSettings())
    pid, _, _, traces_pid = run_suite(vehicle, ControllerSettings(controller="pid"))
    _, solves_sqp3, _, _ = run_suite(vehicle, ControllerSettings(sqp_max_iter=3))
    ipopt, solves_ipopt, cpu_ipopt, _ = run_suite(vehicle, ControllerSettings(solver="ipopt"))

    drag = {(f, e): drag_case(vehicle, f, e) for f in (2.0, 0.5) for e in (True, False)}

    def level_rms(res: dict[str, dict[str, float]], level: str, dirs: tuple[str, ...]) -> float:
        return float(np.mean([res[f"{d}_{level}"]["rms"] for d in dirs]))

    trans, rot = ("forward", "backward"), ("left", "right")
    motions = [k for k in mpc if not k.startswith("hold")]
    f_all_max = max(max(m["f_max_n"] for m in r.values()) for r in (mpc, pid, ipopt))
    f_all_min = min(min(m["f_min_n"] for m in r.values()) for r in (mpc, pid, ipopt))
    figures = {
        "mpc_solve_ms_p50": (median(solves_rti) * 1e3, "ms"),
        "mpc_solve_ms_p99": (percentile(solves_rti, 99) * 1e3, "ms"),
        "mpc_solve_cpu_ms_p50": (median(cpu_rti) * 1e3, "ms"),
        "mpc_solve_cpu_ms_p99": (percentile(cpu_rti, 99) * 1e3, "ms"),
        "mpc_ipopt_solve_cpu_ms_p50": (median(cpu_ipopt) * 1e3, "ms"),
        "mpc_sqp3_solve_ms_p50": (median(solves_sqp3) * 1e3, "ms"),
        "mpc_ipopt_solve_ms_p50": (median(solves_ipopt) * 1e3, "ms"),
        "mpc_ipopt_solve_ms_p99": (percentile(solves_ipopt, 99) * 1e3, "ms"),
        "mpc_ipopt_vs_rti_solve_ratio": (median(solves_ipopt) / median(solves_rti), "x"),
        "mpc_track_rms_low": (level_rms(mpc, "low", trans), "m/s"),
        "mpc_track_rms_medium": (level_rms(mpc, "medium", trans), "m/s"),
        "mpc_track_rms_high": (level_rms(mpc, "high", trans), "m/s"),
        "mpc_track_rms_rot_low": (level_rms(mpc, "low", rot), "rad"),
        "mpc_track_rms_rot_medium": (level_rms(mpc, "medium", rot), "rad"),
        "mpc_track_rms_rot_high": (level_rms(mpc, "high", rot), "rad"),
        "pid_track_rms_low": (level_rms(pid, "low", trans), "m/s"),
        "pid_track_rms_medium": (level_rms(pid, "medium", trans), "m/s"),
        "pid_track_rms_high": (level_rms(pid, "high", trans), "m/s"),
        "mpc_ipopt_track_rms_medium": (level_rms(ipopt, "medium", trans), "m/s"),
        "mpc_track_rmse_forward_medium_mps": (mpc["forward_medium"]["rms"], "m/s"),
        "pid_track_rmse_forward_medium_mps": (pid["forward_medium"]["rms"], "m/s"),
        "mpc_vs_pid_rmse_ratio": (float(np.mean([mpc[k]["rms"] / pid[k]["rms"] for k in motions])), "ratio"),
        "mpc_stop_residual_mps": (max(mpc[k]["residual_mps"] for k in motions), "m/s"),
        "mpc_brake_residual_mps": (max(mpc[k]["residual_mps"] for k in motions), "m/s"),
        "mpc_brake_residual_radps": (max(mpc[k]["residual_radps"] for k in motions), "rad/s"),
        "pid_stop_residual_mps": (max(pid[k]["residual_mps"] for k in motions), "m/s"),
        "mpc_settle_s_max": (max(mpc[k]["settle_s"] for k in motions), "s"),
        "pid_settle_s_max": (max(pid[k]["settle_s"] for k in motions), "s"),
        "mpc_travel_err_pct_worst": (max(abs(mpc[k]["travel_err_pct"]) for k in motions), "%"),
        "pid_travel_err_pct_worst": (max(abs(pid[k]["travel_err_pct"]) for k in motions), "%"),
        "mpc_hold_drift_m_worst": (max(mpc[f"hold_{lv}"]["drift_m"] for lv in HOLD_CURRENT_MPS), "m"),
        "mpc_commands_done": (sum(m["done"] for m in mpc.values()), "of 15"),
        "mpc_thrust_max_n": (f_all_max, "N"),
        "mpc_thrust_min_n": (f_all_min, "N"),
        "drag_estimate_error_pct": (max(drag[(2.0, True)][0], drag[(0.5, True)][0]), "%"),
        "drag_track_rms_2x_on": (drag[(2.0, True)][1], "m/s"),
        "drag_track_rms_2x_off": (drag[(2.0, False)][1], "m/s"),
        "drag_track_rms_half_on": (drag[(0.5, True)][1], "m/s"),
        "drag_track_rms_half_off": (drag[(0.5, False)][1], "m/s"),
    }
    record(figures)
    if args.table or args.plots:
        print(table(mpc, pid))
    if args.plots:
        for p in plots(traces_mpc, traces_pid, args.plots):
            print(f"wrote {p}")


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
