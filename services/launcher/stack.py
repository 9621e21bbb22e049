"""The stack file of `uvla up`: which services to start, with which config, in which order."""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Iterable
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
        return Stack(router_listen=self.router_listen, services=chosen)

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
    listen = router.get("listen", "tcp/127.0.0.1:7447")
    if not isinstance(listen, str) or "/" not in listen:
        raise StackError(f"router.listen: expected an endpoint like tcp/127.0.0.1:7447, got {listen!r}")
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
    stack = Stack(router_listen=listen, services=tuple(specs))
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
