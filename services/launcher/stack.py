"""The stack file of `uvla up`: which services to start, with which config, in which order.

Also the stack-level check (`check_stack`, `check_timing`): settings that several services must
agree on but each reads from its own file. Today: the control period (sim `period_s`, mpc
`control.dt_s`, cerebellum `step_s`, link_emu `step_s`) and the camera decimation (camera
`decimation`, sim `camera_decimation`, cerebellum `frame_decimation_steps` when > 0). A stack whose
resolved configs disagree is refused before anything starts, with every key and value named.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import os
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
DEFAULT_STACK = REPO / "deploy" / "local" / "stack.toml"


class StackError(ValueError):
    """The stack file is invalid; the message names the entry and field."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class ServiceSpec:
    name: str
    module: str
    config: str = ""  # TOML path, relative to the repo root unless absolute
    args: tuple[str, ...] = ()
    after: tuple[str, ...] = ()  # services that must be ready before this one starts
    metrics: bool = True
    health: str = ""  # liveliness name to wait for (defaults to `name`)
    env: tuple[str, ...] = ()  # environment variables it needs beyond the launcher's base set

    @property
    def health_name(self) -> str:
        return self.health or self.name

    def config_path(self, root: Path = REPO) -> Path | None:
        if not self.config:
            return None
        p = Path(self.config)
        return p if p.is_absolute() else root / p


@dataclasses.dataclass(frozen=True, kw_only=True)
class Stack:
    router_listen: str
    services: tuple[ServiceSpec, ...]
    # The router relays every state and command of the control loop: under load it must not wait
    # behind busy neighbours any more than the simulator and the MPC do (shared/sched.py).
    router_raise_priority: bool = False

    def names(self) -> list[str]:
        return [s.name for s in self.services]

    def select(self, only: Iterable[str] = (), without: Iterable[str] = ()) -> Stack:
        only, without = set(only), set(without)
        for n in only | without:
            if n not in self.names():
                raise StackError(f"unknown service {n!r} (stack has: {', '.join(self.names())})")
        chosen = tuple(s for s in self.services if (not only or s.name in only) and s.name not in without)
        names = {s.name for s in chosen}
        # Dependencies on services left out are dropped, so a partial stack still starts.
        chosen = tuple(dataclasses.replace(s, after=tuple(a for a in s.after if a in names)) for s in chosen)
        return dataclasses.replace(self, services=chosen)

    def start_order(self) -> list[list[ServiceSpec]]:
        """Groups of services: each group depends only on earlier groups (topological layers)."""
        remaining = {s.name: s for s in self.services}
        done: set[str] = set()
        layers: list[list[ServiceSpec]] = []
        while remaining:
            layer = [s for s in remaining.values() if set(s.after) <= done]
            if not layer:
                raise StackError(f"dependency cycle among: {', '.join(sorted(remaining))}")
            layers.append(layer)
            for s in layer:
                done.add(s.name)
                del remaining[s.name]
        return layers


_SERVICE_FIELDS = {f.name for f in dataclasses.fields(ServiceSpec)} - {"name"}


def parse_stack(data: dict[str, Any]) -> Stack:
    unknown = set(data) - {"router", "services"}
    if unknown:
        raise StackError(f"unknown top-level key {sorted(unknown)[0]!r}")
    router = data.get("router", {})
    bad = set(router) - {"listen", "raise_priority"}
    if bad:
        raise StackError(f"router: unknown field {sorted(bad)[0]!r}")
    listen = router.get("listen", "tcp/127.0.0.1:7447")
    if not isinstance(listen, str) or "/" not in listen:
        raise StackError(f"router.listen: expected an endpoint like tcp/127.0.0.1:7447, got {listen!r}")
    raise_priority = router.get("raise_priority", False)
    if not isinstance(raise_priority, bool):
        raise StackError(f"router.raise_priority: expected true/false, got {raise_priority!r}")
    specs = []
    for name, entry in (data.get("services") or {}).items():
        if not isinstance(entry, dict):
            raise StackError(f"services.{name}: expected a table")
        bad = set(entry) - _SERVICE_FIELDS
        if bad:
            raise StackError(f"services.{name}: unknown field {sorted(bad)[0]!r}")
        if not isinstance(entry.get("module"), str):
            raise StackError(f"services.{name}.module: required (a Python module run with -m)")
        try:
            spec = ServiceSpec(
                name=name,
                module=entry["module"],
                config=str(entry.get("config", "")),
                args=tuple(str(a) for a in entry.get("args", ())),
                after=tuple(str(a) for a in entry.get("after", ())),
                metrics=bool(entry.get("metrics", True)),
                health=str(entry.get("health", "")),
                env=tuple(str(e) for e in entry.get("env", ())),
            )
        except (TypeError, ValueError) as e:
            raise StackError(f"services.{name}: {e}") from None
        specs.append(spec)
    names = {s.name for s in specs}
    for s in specs:
        for a in s.after:
            if a not in names:
                raise StackError(f"services.{s.name}.after: unknown service {a!r}")
    stack = Stack(router_listen=listen, services=tuple(specs), router_raise_priority=raise_priority)
    stack.start_order()  # raises on a cycle
    return stack


def load_stack(path: str | Path = DEFAULT_STACK) -> Stack:
    p = Path(path)
    try:
        return parse_stack(tomllib.loads(p.read_text()))
    except FileNotFoundError:
        raise StackError(f"stack file not found: {p}") from None
    except tomllib.TOMLDecodeError as e:
        raise StackError(f"stack file {p}: {e}") from None


# --- the stack-level check ---------------------------------------------------------------------

# The config class of each service module, loaded the way its process loads it (service name =
# the module's last part: its TOML table and environment prefix).
CONFIG_CLASSES: dict[str, str] = {
    "services.sim": "services.sim.service:SimConfig",
    "services.mpc": "services.mpc.service:MpcConfig",
    "services.camera": "services.camera.service:CameraConfig",
    "services.cerebellum": "services.cerebellum.config:CerebellumConfig",
    "services.link_emu": "services.link_emu.service:LinkEmuConfig",
    "services.brain_gateway": "services.brain_gateway.service:BrainGatewayConfig",
    "services.enhance": "services.enhance.service:EnhanceConfig",
    "services.heuristic_vlm": "services.heuristic_vlm.service:HeuristicVlmConfig",
    "services.recorder": "services.recorder.service:RecorderConfig",
    "services.diag": "services.diag.service:DiagConfig",
    "services.mavlink_bridge": "services.mavlink_bridge.service:MavlinkBridgeConfig",
    "services.ardusub_emu": "services.ardusub_emu.service:ArduSubEmuConfig",
    "services.foxglove_live": "services.foxglove_live.config:FoxgloveLiveConfig",
    "services.ros2_bridge": "services.ros2_bridge.config:Ros2BridgeConfig",
    "services.sonar": "services.sonar.config:SonarConfig",
    "services.ping360_emu": "services.ping360_emu.service:Ping360EmuConfig",
}

# (what, ((service, dotted key), ...), zero means "not set"): values that must be equal.
PERIOD_KEYS = (("sim", "period_s"), ("mpc", "control.dt_s"), ("cerebellum", "step_s"), ("link_emu", "step_s"))
DECIMATION_KEYS = (
    ("camera", "decimation"),
    ("sim", "camera_decimation"),
    ("cerebellum", "frame_decimation_steps"),
)
AGREEING_KEYS: tuple[tuple[str, tuple[tuple[str, str], ...], bool], ...] = (
    ("control periods", PERIOD_KEYS, False),
    ("camera decimations", DECIMATION_KEYS, True),
)


def config_class(module: str) -> type[Any] | None:
    """The config dataclass of a service module (`services.sim` -> SimConfig), None if unknown."""
    path = CONFIG_CLASSES.get(module)
    if path is None:
        return None
    mod, cls = path.split(":")
    out: type[Any] = getattr(importlib.import_module(mod), cls)
    return out


def _get(cfg: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        cfg = getattr(cfg, part, None)
    return cfg


def check_timing(configs: Mapping[str, Any]) -> None:
    """Raise StackError if resolved configs (service name -> config) disagree on a period or decimation."""
    for what, keys, zero_unset in AGREEING_KEYS:
        found = [
            (f"{svc}.{key}", v)
            for svc, key in keys
            if svc in configs and (v := _get(configs[svc], key)) is not None
        ]
        found = [(k, v) for k, v in found if not (zero_unset and v == 0)]
        if any(not math.isclose(v, found[0][1], rel_tol=1e-9) for _, v in found):
            listed = ", ".join(f"{k} = {v}" for k, v in found)
            raise StackError(f"{what} disagree: {listed} (they must be equal)")


def _args_config(args: Sequence[str]) -> tuple[str | None, list[str]]:
    """The `--config` file and `--set` items among a stack entry's extra args."""
    file, sets = None, []
    for flag, value in zip(args, args[1:], strict=False):
        if flag in ("--config", "-c"):
            file = value
        elif flag == "--set":
            sets.append(value)
    return file, sets


def resolved_configs(
    stack: Stack, overrides: Mapping[str, Sequence[str]], env: Mapping[str, str], root: Path = REPO
) -> dict[str, Any]:
    """Each checked service's config as its process will resolve it: file, environment, --set."""
    from shared.config import ConfigError, load  # the launcher imports no service code until here

    checked = {svc for _, keys, _ in AGREEING_KEYS for svc, _ in keys}
    out: dict[str, Any] = {}
    for spec in stack.services:
        service = spec.module.rsplit(".", 1)[-1]
        if service not in checked or (cls := config_class(spec.module)) is None:
            continue
        path = spec.config_path(root)
        arg_file, arg_sets = _args_config(spec.args)
        sets = [*arg_sets, *overrides.get(spec.name, [])]
        try:
            out[service] = load(cls, service, file=arg_file or path, env=env, overrides=sets)
        except ConfigError as e:
            raise StackError(f"services.{spec.name}: {e}") from None
    return out


def check_stack(
    stack: Stack, overrides: Mapping[str, Sequence[str]] | None = None, env: Mapping[str, str] | None = None
) -> None:
    """The stack-level check of `uvla up` and `uvla mission`: StackError naming the disagreeing keys."""
    check_timing(resolved_configs(stack, overrides or {}, os.environ if env is None else env))
