"""`uvla mission`, `uvla demo`, `uvla replay`."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import BinaryIO

from services.mission.runner import MissionOptions, run_mission
from shared.runtime import EXIT_CONFIG, EXIT_OK

CASE_STUDY = "Go to the farthest pillar while avoiding the middle one."


def mission_parser(prog: str = "uvla mission") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="Run a mission end to end on the local stack")
    p.add_argument("text", help="the mission, in plain language")
    p.add_argument("--scenario", default="case_study", help="built-in name (uvla scenarios) or a TOML file")
    p.add_argument(
        "--mode", choices=["dbm", "sbm"], default="dbm", help="dual brain or the single-brain baseline"
    )
    p.add_argument(
        "--controller",
        choices=["mpc", "pid"],
        default="mpc",
        help="motion controller: the zero-data MPC (default) or the PID baseline",
    )
    p.add_argument(
        "--enhance",
        choices=["on", "off"],
        default="on",
        help="image enhancement before the cerebellum sees a frame (default on)",
    )
    p.add_argument(
        "--turbidity", type=float, default=-1.0, metavar="NTU", help="override the scenario's water"
    )
    p.add_argument("--link", default="", help="underwater link profile (e.g. acoustic_m64, none)")
    p.add_argument(
        "--submerged",
        action="store_true",
        help="no surface window: only the underwater link from t=0 (the plan crosses the modem)",
    )
    p.add_argument("--seed", type=int, default=-1, help="random seed (default: the scenario's)")
    p.add_argument(
        "--sonar",
        choices=["on", "off"],
        default="off",
        help="the scanning sonar: its fan as the executor's second image and the collision guard",
    )
    p.add_argument(
        "--fence",
        choices=["on", "off"],
        default="on",
        help="the scenario's tank walls as the collision guard's geofence (default on)",
    )
    t = p.add_mutually_exclusive_group()
    t.add_argument(
        "--lockstep", dest="lockstep", action="store_true", default=True, help="deterministic (default)"
    )
    t.add_argument("--realtime", dest="lockstep", action="store_false", help="sim on the wall clock")
    p.add_argument(
        "--vehicle",
        choices=["sim", "mavlink"],
        default="sim",
        dest="vehicle_link",
        help="sim: the native simulator; mavlink: ArduSub emulator + MAVLink bridge (real time)",
    )
    p.add_argument("--report", default="out/mission", metavar="DIR", help="report and recording directory")
    p.add_argument("--local-url", default="", help="cerebellum model endpoint (OpenAI-compatible base URL)")
    p.add_argument("--local-model", default="", help="the model name the cerebellum asks for at --local-url")
    p.add_argument("--cloud-url", default="", help="cloud-brain model endpoint")
    p.add_argument("--cloud-model", default="", help="the model name the cloud brain asks for at --cloud-url")
    p.add_argument(
        "--think-latency", type=float, default=-1.0, metavar="S", help="sim seconds charged per decision"
    )
    p.add_argument(
        "--wall-limit",
        type=float,
        default=600.0,
        metavar="S",
        help="give up after this many wall-clock seconds (default 600)",
    )
    p.add_argument(
        "--set", action="append", default=[], metavar="SVC.KEY=VALUE", help="any service config override"
    )
    p.add_argument("--foxglove", action="store_true", help="watch it live in Foxglove (ws://127.0.0.1:8765)")
    p.add_argument("--ros2", action="store_true", help="bridge it to ROS 2 (DDS domain 0) while it runs")
    return p


def options_from(args: argparse.Namespace) -> MissionOptions:
    from services.cli import _overrides

    if getattr(args, "vehicle_link", "sim") == "mavlink":
        return mavlink_options(_options(args, _overrides))
    return _options(args, _overrides)


def mavlink_options(o: MissionOptions) -> MissionOptions:
    """The same mission through MAVLink: emulator + bridge in the simulator's place, real time only
    (MAVLink has no lockstep); the simulator follows the vehicle; the controller and the thinkers on
    the wall clock, the link emulator on the episode's clock (the follower's `sim/clock`, from the
    mission's start), so the scenario's surfacing windows open with the mission, not the stack."""
    from services.launcher.stack import REPO

    q = '"' + o.scenario.replace("\\", "\\\\").replace('"', '\\"') + '"'
    extra = {svc: list(items) for svc, items in o.extra.items()}
    for svc in ("camera", "mpc", "cerebellum"):
        extra.setdefault(svc, []).insert(0, 'clock="wall"')
    extra["cerebellum"].insert(1, "wait_for_vehicle=true")  # no step before the bridge's preflight passed
    extra.setdefault("sim", []).insert(0, 'mode="follow"')
    extra.setdefault("ardusub_emu", []).extend([f"scenario={q}", f"seed={o.seed}"])
    o.stack_file = str(REPO / "deploy" / "local" / "stack_mavlink.toml")
    o.lockstep = False
    o.extra = extra
    return o


def _options(
    args: argparse.Namespace, _overrides: Callable[[list[str]], dict[str, list[str]]]
) -> MissionOptions:
    return MissionOptions(
        text=args.text,
        scenario=args.scenario,
        mode=args.mode,
        controller=args.controller,
        enhance=args.enhance == "on",
        turbidity_ntu=args.turbidity,
        link=args.link,
        seed=args.seed,
        surfacing="never" if args.submerged else "",
        lockstep=args.lockstep,
        report_dir=args.report,
        local_url=args.local_url,
        local_model=args.local_model,
        cloud_url=args.cloud_url,
        cloud_model=args.cloud_model,
        think_latency_s=args.think_latency,
        wall_limit_s=args.wall_limit,
        sonar=args.sonar == "on",
        fence=args.fence == "on",
        extra=_overrides(args.set),
    )


def cmd_mission(argv: Sequence[str]) -> int:
    args = mission_parser().parse_args(argv)
    try:
        opts = options_from(args)
    except ValueError as e:
        print(f"uvla mission: {e}", file=sys.stderr)
        return EXIT_CONFIG
    if args.foxglove or args.ros2:
        from services.cli import with_adapters
        from services.launcher.stack import StackError, load_stack

        try:
            stack = with_adapters(load_stack(opts.stack_file), foxglove=args.foxglove, ros2=args.ros2)
        except StackError as e:
            print(f"uvla mission: {e}", file=sys.stderr)
            return EXIT_CONFIG
        return run_mission(opts, stack=stack).code
    return run_mission(opts).code


def cmd_demo(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(
        prog="uvla demo", description="The paper's case study on the embedded default"
    )
    p.add_argument("--report", default="out/demo", metavar="DIR", help="report and recording directory")
    args = p.parse_args(argv)
    print(
        "UnderwaterVLA demo: the paper's case study (three pillars; reach the farthest, avoid the middle one),"
    )
    print("lockstep simulation, embedded rule-based models behind the OpenAI-compatible API.")
    return run_mission(MissionOptions(text=CASE_STUDY, report_dir=args.report)).code


def cmd_replay(argv: Sequence[str]) -> int:
    from mcap.exceptions import InvalidMagic
    from mcap.stream_reader import read_magic

    from services.mission.report import write_report
    from services.recorder.mcap_log import read_recording

    p = argparse.ArgumentParser(prog="uvla replay", description="Rebuild a mission report from a recording")
    p.add_argument("recording", help="an .mcap file written by the recorder")
    p.add_argument("--out", default="", help="report directory (default: beside the recording, replay/)")
    p.add_argument("--scenario", default="", help="scenario name or file (default: from the recording)")
    args = p.parse_args(argv)
    path = Path(args.recording)
    if not path.is_file():
        print(f"uvla replay: no such file: {path}", file=sys.stderr)
        return EXIT_CONFIG
    # Checked before anything is written: a report of a file that is no recording would be made up.
    try:
        with path.open("rb") as fh:
            read_magic(ReadAll(fh))  # type: ignore[arg-type]  # mcap types its readers by protocol, ReadAll is one
    except (InvalidMagic, EOFError, OSError) as e:
        print(f"uvla replay: {path} is not an MCAP recording ({type(e).__name__}: {e})", file=sys.stderr)
        return EXIT_CONFIG
    records = read_recording(path)
    if not records:
        print(f"uvla replay: {path} holds no messages: there is nothing to report", file=sys.stderr)
        return EXIT_CONFIG
    out = Path(args.out) if args.out else path.parent / "replay"
    print(write_report(path, out, scenario=args.scenario, records=records))
    return EXIT_OK


class ReadAll:
    """A stream whose read(n) returns n bytes or raises EOFError (what mcap's read_magic expects)."""

    def __init__(self, fh: BinaryIO) -> None:
        self._fh = fh

    def read(self, n: int) -> bytes:
        data = self._fh.read(n)
        if len(data) < n:
            raise EOFError(f"the file ends after {len(data)} bytes")
        return data


def cmd_bench(argv: Sequence[str]) -> int:
    usage = (
        "usage: uvla bench success|layout [options]   (the success-rate benchmark and its procedural "
        "layouts; the micro-benchmarks are `make bench`)"
    )
    if argv and argv[0] in ("-h", "--help"):
        print(usage)
        return EXIT_OK
    if argv and argv[0] == "layout":
        from services.mission.evaluation.generators import main as layout_main

        return layout_main(list(argv[1:]))
    if not argv or argv[0] != "success":
        print(usage, file=sys.stderr)
        return EXIT_CONFIG
    from services.mission.benchmark import main

    return main(list(argv[1:]))
