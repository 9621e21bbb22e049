"""`uvla mission`, `uvla demo`, `uvla replay`."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from services.mission.runner import MissionOptions, run_mission
from shared.runtime import EXIT_CONFIG, EXIT_OK

CASE_STUDY = "Go to the farthest pillar while avoiding the middle one."


def mission_parser(prog: str = "uvla mission") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="Run a mission end to end on the local stack")
    p.add_argument("text", help="the mission, in plain language")
    p.add_argument("--scenario", default="case_study", help="built-in name (uvla scenarios) or a TOML file")
    p.add_argument("--mode", choices=["dbm", "sbm"], default="dbm", help="dual brain or the single-brain baseline")
    p.add_argument("--controller", choices=["mpc", "pid"], default="mpc")
    p.add_argument("--enhance", choices=["on", "off"], default="on")
    p.add_argument("--turbidity", type=float, default=-1.0, metavar="NTU", help="override the scenario's water")
    p.add_argument("--link", default="", help="underwater link profile (e.g. acoustic_m64, none)")
    p.add_argument("--seed", type=int, default=-1)
    t = p.add_mutually_exclusive_group()
    t.add_argument("--lockstep", dest="lockstep", action="store_true", default=True, help="deterministic (default)")
    t.add_argument("--realtime", dest="lockstep", action="store_false", help="sim on the wall clock")
    p.add_argument("--report", default="out/mission", metavar="DIR", help="report and recording directory")
    p.add_argument("--local-url", default="", help="cerebellum model endpoint (OpenAI-compatible base URL)")
    p.add_argument("--local-model", default="")
    p.add_argument("--cloud-url", default="", help="cloud-brain model endpoint")
    p.add_argument("--cloud-model", default="")
    p.add_argument("--think-latency", type=float, default=-1.0, metavar="S", help="sim seconds charged per decision")
    p.add_argument("--wall-limit", type=float, default=600.0, metavar="S")
    p.add_argument("--set", action="append", default=[], metavar="SVC.KEY=VALUE", help="any service config override")
    return p


def options_from(args: argparse.Namespace) -> MissionOptions:
    from services.cli import _overrides

    return MissionOptions(
        text=args.text, scenario=args.scenario, mode=args.mode, controller=args.controller,
        enhance=args.enhance == "on", turbidity_ntu=args.turbidity, link=args.link, seed=args.seed,
        lockstep=args.lockstep, report_dir=args.report, local_url=args.local_url, local_model=args.local_model,
        cloud_url=args.cloud_url, cloud_model=args.cloud_model, think_latency_s=args.think_latency,
        wall_limit_s=args.wall_limit, extra=_overrides(args.set),
    )  # fmt: skip


def cmd_mission(argv: Sequence[str]) -> int:
    args = mission_parser().parse_args(argv)
    try:
        opts = options_from(args)
    except ValueError as e:
        print(f"uvla mission: {e}", file=sys.stderr)
        return EXIT_CONFIG
    return run_mission(opts).code


def cmd_demo(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(prog="uvla demo", description="The paper's case study on the embedded default")
    p.add_argument("--report", default="out/demo")
    args = p.parse_args(argv)
    print("UnderwaterVLA demo: the paper's case study (three pillars; reach the farthest, avoid the middle one),")
    print("lockstep simulation, embedded rule-based models behind the OpenAI-compatible API.")
    return run_mission(MissionOptions(text=CASE_STUDY, report_dir=args.report)).code


def cmd_replay(argv: Sequence[str]) -> int:
    from services.mission.report import write_report

    p = argparse.ArgumentParser(prog="uvla replay", description="Rebuild a mission report from a recording")
    p.add_argument("recording", help="an .mcap file written by the recorder")
    p.add_argument("--out", default="", help="report directory (default: beside the recording, replay/)")
    p.add_argument("--scenario", default="", help="scenario name or file (default: from the recording)")
    args = p.parse_args(argv)
    path = Path(args.recording)
    if not path.is_file():
        print(f"uvla replay: no such file: {path}", file=sys.stderr)
        return EXIT_CONFIG
    out = Path(args.out) if args.out else path.parent / "replay"
    print(write_report(path, out, scenario=args.scenario))
    return EXIT_OK


def cmd_bench(argv: Sequence[str]) -> int:
    if argv and argv[0] == "layout":
        from services.mission.evaluation.generators import main as layout_main

        return layout_main(list(argv[1:]))
    if not argv or argv[0] != "success":
        print("usage: uvla bench success|layout [options]   (the micro-benchmarks are `make bench`)", file=sys.stderr)
        return EXIT_CONFIG
    from services.mission.benchmark import main

    return main(list(argv[1:]))
