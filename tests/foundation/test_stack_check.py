"""The stack-level check: periods and camera decimations that several services read must agree."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from services.launcher.stack import REPO, StackError, check_stack, check_timing, load_stack, resolved_configs
from services.mission.inprocess import run_composed
from services.mission.runner import MissionOptions, overrides
from shared import keys
from shared.bus import ZenohBus
from shared.messages import Ping
from tests.support import bus_config, start_router


def test_the_local_stack_agrees() -> None:
    stack = load_stack()
    check_stack(stack, {}, env={})
    cfgs = resolved_configs(stack, {}, env={})
    assert set(cfgs) == {"sim", "mpc", "camera", "cerebellum", "link_emu"}
    assert cfgs["mpc"].control.dt_s == cfgs["sim"].period_s == cfgs["cerebellum"].step_s == 0.02
    assert (
        cfgs["camera"].decimation
        == cfgs["sim"].camera_decimation
        == cfgs["cerebellum"].frame_decimation_steps
    )


PERIODS = ["mpc.control.dt_s = 0.02", "cerebellum.step_s = 0.02", "link_emu.step_s = 0.02"]
DECIMATIONS = ["sim.camera_decimation = 5", "cerebellum.frame_decimation_steps = 5"]


@pytest.mark.parametrize(
    ("sets", "named"),
    [
        ({"sim": ["period_s=0.05"]}, ["sim.period_s = 0.05", *PERIODS]),
        ({"mpc": ["control.dt_s=0.01"]}, ["mpc.control.dt_s = 0.01", "sim.period_s = 0.02"]),
        ({"cerebellum": ["step_s=0.04"]}, ["cerebellum.step_s = 0.04"]),
        ({"camera": ["decimation=4"]}, ["camera.decimation = 4", *DECIMATIONS]),
        ({"sim": ["camera_decimation=10"]}, ["sim.camera_decimation = 10"]),
    ],
)
def test_disagreeing_settings_are_refused_naming_every_key(
    sets: dict[str, list[str]], named: list[str]
) -> None:
    with pytest.raises(StackError) as e:
        check_stack(load_stack(), sets, env={})
    for text in named:
        assert text in str(e.value)


def test_the_environment_counts_as_the_process_would_see_it() -> None:
    with pytest.raises(StackError, match="sim.period_s = 0.04"):
        check_stack(load_stack(), {}, env={"UVLA_SIM__PERIOD_S": "0.04"})


def test_an_unset_frame_decimation_is_not_compared() -> None:
    cfgs = resolved_configs(
        load_stack(), {"cerebellum": ["frame_decimation_steps=0"], "camera": ["decimation=5"]}, {}
    )
    check_timing(cfgs)


def test_a_bad_value_names_the_service_and_key() -> None:
    with pytest.raises(StackError, match=r"services\.mpc: control\.dt_s"):
        check_stack(load_stack(), {"mpc": ["control.dt_s=-1"]}, env={})


def test_the_check_runs_in_process_too() -> None:
    opts = MissionOptions(text="Go to the farthest pillar.")
    sets = overrides(opts)
    sets["mpc"].append("control.dt_s=0.05")
    with pytest.raises(StackError, match="mpc.control.dt_s = 0.05"):
        run_composed(opts, sets)


@pytest.mark.parametrize(
    "argv",
    [
        ["up", "--set", "sim.period_s=0.05"],
        ["mission", "Go to the farthest pillar.", "--set", "camera.decimation=2", "--report", "{tmp}"],
    ],
)
def test_uvla_up_and_mission_refuse_before_starting_anything(argv: list[str], tmp_path: Path) -> None:
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    cmd = [sys.executable, "-m", "services.cli", *argv]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "disagree" in r.stderr and (
        "sim.period_s = 0.05" in r.stderr or "camera.decimation = 2" in r.stderr
    )
    assert "started" not in r.stdout + r.stderr  # no router, no service


def test_the_stack_router_raises_its_priority_threads_started_later_included(prefix: str) -> None:
    """The router relays the control loop; its link threads start when a client connects."""
    assert load_stack().router_raise_priority
    router = start_router(extra=["--raise-priority"])
    try:
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            bus.publish(keys.DIAG_PING, Ping(seq=1, sent_ns=0))  # traffic through the router's link threads
            tids = [int(t) for t in os.listdir(f"/proc/{router.proc.pid}/task")]
            policies = {os.sched_getscheduler(t) for t in tids}
            nices = {os.getpriority(os.PRIO_PROCESS, t) for t in tids}
    finally:
        router.stop()
    assert len(tids) > 4
    # As permitted here: all FIFO, or all at nice -10, or (no permission at all) unchanged.
    assert policies == {os.SCHED_FIFO} or nices == {-10} or (policies == {os.SCHED_OTHER} and nices == {0})
