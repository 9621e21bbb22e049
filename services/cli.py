"""`uvla`: one command line for the whole stack.

uvla up [--only sim,mpc] [--json]     router + services as supervised local processes
        [--foxglove] [--ros2]         ... plus the Foxglove live view / the ROS 2 bridge
uvla foxglove [--connect EP]          the Foxglove live view of a running stack (ws://127.0.0.1:8765)
uvla router [--listen EP]             a Zenoh router alone
uvla ping [--count N] [--size B]      bus round trips through the diag service
uvla status                           which services' health tokens are visible
uvla scenarios                        the built-in scenarios
uvla mission "<text>" [options]       run a mission end to end (see `uvla mission -h`)
uvla demo                             the paper's case study on the embedded default
uvla fleet --vehicles 3 [--scenario S]   several vehicles on one shore (router, gateway, model server)
uvla replay <file.mcap>               rebuild a mission report from a recording
uvla export <file.mcap> --ros2-bag DIR   a recording as a ROS 2 bag
uvla bench success [options]          the success-rate benchmark (see `uvla bench success -h`)
uvla visibility [--ntu 0.5,5]         measured visibility range per object kind and turbidity
uvla faults [--faults kill_mpc,...]   fault injection on real missions, with a table of outcomes
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from shared.runtime import EXIT_CONFIG, EXIT_FAILURE, EXIT_OK

if TYPE_CHECKING:
    from services.launcher.stack import Stack


def _overrides(items: Sequence[str]) -> dict[str, list[str]]:
    """`--set sim.mode=lockstep` -> {"sim": ["mode=lockstep"]}."""
    out: dict[str, list[str]] = {}
    for item in items:
        svc, sep, rest = item.partition(".")
        if not sep or "=" not in rest:
            raise ValueError(f"--set expects <service>.<key>=<value>, got {item!r}")
        out.setdefault(svc, []).append(rest)
    return out


ADAPTERS = "deploy/local/adapters.toml"  # the outward-looking adapters `--foxglove` / `--ros2` add


def with_adapters(stack: Stack, foxglove: bool = False, ros2: bool = False) -> Stack:
    """The stack plus the Foxglove live view and/or the ROS 2 bridge (they only read the bus)."""
    from services.launcher.stack import REPO, load_stack

    names = [n for n, on in (("foxglove_live", foxglove), ("ros2_bridge", ros2)) if on]
    if not names:
        return stack
    extra = load_stack(REPO / ADAPTERS).select(only=names)
    return dataclasses.replace(stack, services=stack.services + extra.services)


def cmd_up(argv: Sequence[str]) -> int:
    from services.launcher.stack import DEFAULT_STACK, StackError, check_stack, load_stack
    from services.launcher.supervisor import Launcher, LaunchOptions

    p = argparse.ArgumentParser(
        prog="uvla up", description="Start the router and the stack's services locally"
    )
    p.add_argument("--stack", default=str(DEFAULT_STACK), help="stack file (TOML)")
    p.add_argument("--only", default="", help="comma-separated services to start")
    p.add_argument("--without", default="", help="comma-separated services to leave out")
    p.add_argument("--listen", default="", help="router endpoint (tcp/127.0.0.1:0 picks a free port)")
    p.add_argument("--connect", default="", help="use this existing router instead of starting one")
    p.add_argument("--vehicle", default="auv0", help="vehicle id: the {v} of every key (default auv0)")
    p.add_argument("--prefix", default="", help="key prefix (a namespace on a shared router)")
    p.add_argument("--set", action="append", default=[], metavar="SVC.KEY=VALUE", help="config override")
    p.add_argument("--json", action="store_true", help="print the services' logs as JSON lines")
    p.add_argument("--prometheus-targets", default="", help="write a Prometheus file_sd JSON here")
    p.add_argument(
        "--foxglove", action="store_true", help="also serve the Foxglove live view (ws://127.0.0.1:8765)"
    )
    p.add_argument("--ros2", action="store_true", help="also run the ROS 2 bridge (DDS domain 0)")
    args = p.parse_args(argv)
    try:
        stack = load_stack(args.stack).select(
            only=[s for s in args.only.split(",") if s], without=[s for s in args.without.split(",") if s]
        )
        stack = with_adapters(stack, foxglove=args.foxglove, ros2=args.ros2)
        overrides = _overrides(args.set)
        check_stack(stack, overrides)
    except (StackError, ValueError) as e:
        print(f"uvla up: {e}", file=sys.stderr)
        return EXIT_CONFIG
    opts = LaunchOptions(
        vehicle_id=args.vehicle,
        key_prefix=args.prefix,
        router=not args.connect,
        router_listen=args.listen,
        connect=args.connect,
        overrides=overrides,
        log_format="json" if args.json else "pretty",
        prometheus_targets=args.prometheus_targets,
    )
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    launcher = Launcher(stack, opts)
    code = EXIT_OK
    try:
        launcher.start()
        launcher.run_until(stop)
    except (StackError, RuntimeError) as e:
        launcher.printer.say(f"error: {e}")
        code = EXIT_FAILURE
    finally:
        launcher.stop()
    return code


def cmd_ping(argv: Sequence[str]) -> int:
    from shared import keys
    from shared.bus import ZenohBus
    from shared.clock import wall_ns
    from shared.config import BusConfig
    from shared.messages import Ping

    p = argparse.ArgumentParser(prog="uvla ping", description="Time bus round trips through the diag service")
    p.add_argument(
        "--connect",
        default="tcp/127.0.0.1:7447",
        metavar="ENDPOINT",
        help="the router to reach (default tcp/127.0.0.1:7447)",
    )
    p.add_argument("--vehicle", default="auv0", help="vehicle id whose diag service answers (default auv0)")
    p.add_argument("--prefix", default="", help="key prefix of the stack (as given to uvla up --prefix)")
    p.add_argument("--count", type=int, default=20, help="pings to send (default 20)")
    p.add_argument("--size", type=int, default=64, help="payload bytes")
    p.add_argument("--interval", type=float, default=0.05, help="seconds between pings")
    args = p.parse_args(argv)
    cfg = BusConfig(
        connect=(args.connect,), vehicle_id=args.vehicle, key_prefix=args.prefix, connect_timeout_ms=5000
    )
    try:
        bus = ZenohBus.open(cfg)
    except ConnectionError as e:
        print(f"uvla ping: {e}", file=sys.stderr)
        return EXIT_FAILURE
    with bus:
        pongs = bus.subscribe(keys.DIAG_PONG)
        pub = bus.publisher(keys.DIAG_PING)
        time.sleep(0.3)  # let the subscription reach the router
        rtts = []
        for seq in range(args.count):
            t = wall_ns()
            pub.put(Ping(stamp_ns=t, seq=seq, sent_ns=t, payload=b"\0" * args.size))
            pong = pongs.wait(1.0)
            while pong is not None and pong.seq != seq:
                pong = pongs.wait(1.0)
            if pong is None:
                print(f"seq={seq} timeout (is the diag service running?)")
            else:
                rtts.append((wall_ns() - pong.sent_ns) / 1e3)
                print(f"seq={seq} rtt={rtts[-1]:.0f} us from {pong.responder}")
            time.sleep(args.interval)
    if not rtts:
        return EXIT_FAILURE
    rtts.sort()
    print(f"{len(rtts)}/{args.count} answered, median {rtts[len(rtts) // 2]:.0f} us, max {rtts[-1]:.0f} us")
    return EXIT_OK if len(rtts) == args.count else EXIT_FAILURE


def cmd_status(argv: Sequence[str]) -> int:
    from shared.bus import ZenohBus
    from shared.config import BusConfig

    p = argparse.ArgumentParser(
        prog="uvla status", description="List the services whose health token is visible"
    )
    p.add_argument(
        "--connect",
        default="tcp/127.0.0.1:7447",
        metavar="ENDPOINT",
        help="the router to ask (default tcp/127.0.0.1:7447)",
    )
    p.add_argument("--vehicle", default="auv0", help="vehicle id (default auv0)")
    p.add_argument("--prefix", default="", help="key prefix of the stack (as given to uvla up --prefix)")
    args = p.parse_args(argv)
    cfg = BusConfig(
        connect=(args.connect,), vehicle_id=args.vehicle, key_prefix=args.prefix, connect_timeout_ms=3000
    )
    try:
        with ZenohBus.open(cfg) as bus:
            alive = sorted(bus.alive_services(1.0))
    except ConnectionError as e:
        print(f"uvla status: {e}", file=sys.stderr)
        return EXIT_FAILURE
    print("\n".join(alive) if alive else "no services visible")
    return EXIT_OK


def cmd_scenarios(argv: Sequence[str]) -> int:
    from shared.scenario import builtin_scenarios, load_scenario

    argparse.ArgumentParser(prog="uvla scenarios", description="List the built-in scenarios").parse_args(argv)
    for name in builtin_scenarios():
        s = load_scenario(name)
        print(f"{name:22s} {s.description}")
    return EXIT_OK


def cmd_foxglove(argv: Sequence[str]) -> int:
    from services.foxglove_live.service import main
    from services.launcher.stack import REPO

    p = argparse.ArgumentParser(
        prog="uvla foxglove",
        description="Serve a running stack live to Foxglove "
        "(Open connection -> Foxglove WebSocket -> ws://HOST:PORT)",
    )
    p.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the stack's Zenoh router")
    p.add_argument("--vehicle", default="auv0", help="vehicle id of the stack to show (default auv0)")
    p.add_argument("--prefix", default="", help="key prefix of the stack")
    p.add_argument(
        "--host", default="127.0.0.1", help="0.0.0.0 to serve other machines (no auth: trusted networks)"
    )
    p.add_argument("--port", type=int, default=8765, help="Foxglove WebSocket port (default 8765)")
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="foxglove_live config override"
    )
    args = p.parse_args(argv)
    sets = [
        f'bus.connect=["{args.connect}"]',
        f'bus.vehicle_id="{args.vehicle}"',
        f'bus.key_prefix="{args.prefix}"',
        f'host="{args.host}"',
        f"port={args.port}",
        *args.set,
    ]
    return main(
        ["--config", str(REPO / "deploy/local/foxglove_live.toml"), *[a for s in sets for a in ("--set", s)]]
    )


def cmd_router(argv: Sequence[str]) -> int:
    from services.router.service import main

    return main(argv)


def _lazy(module: str, func: str) -> Callable[[Sequence[str]], int]:
    def run(argv: Sequence[str]) -> int:
        import importlib

        return int(getattr(importlib.import_module(module), func)(argv))

    return run


COMMANDS: dict[str, Callable[[Sequence[str]], int]] = {
    "up": cmd_up,
    "router": cmd_router,
    "ping": cmd_ping,
    "status": cmd_status,
    "scenarios": cmd_scenarios,
    "mission": _lazy("services.mission.cli", "cmd_mission"),
    "demo": _lazy("services.mission.cli", "cmd_demo"),
    "fleet": _lazy("services.mission.fleet", "main"),
    "replay": _lazy("services.mission.cli", "cmd_replay"),
    "export": _lazy("services.mission.export", "main"),
    "foxglove": cmd_foxglove,
    "bench": _lazy("services.mission.cli", "cmd_bench"),
    "faults": _lazy("services.mission.faults", "main"),
    "visibility": _lazy("services.mission.evaluation.visibility", "main"),
}


USAGE = "usage: uvla <command> [options]   (uvla <command> --help: its options; uvla --version)\n"


def main(argv: Sequence[str] | None = None) -> int:
    from shared.runtime import VERSION

    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE + (__doc__ or ""), file=sys.stdout if argv else sys.stderr)
        return EXIT_OK if argv else EXIT_CONFIG
    if argv[0] in ("-V", "--version"):
        print(f"uvla {VERSION}")
        return EXIT_OK
    cmd = COMMANDS.get(argv[0])
    if cmd is None:
        print(f"uvla: unknown command {argv[0]!r}\n{USAGE}{__doc__}", file=sys.stderr)
        return EXIT_CONFIG
    return cmd(argv[1:])


if __name__ == "__main__":
    raise SystemExit(main())
