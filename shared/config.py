"""Service configuration: one frozen dataclass per service, loaded in layers.

Layers, later wins: defaults in code -> TOML file (its `[<service>]` table, or the whole file)
-> environment `UVLA_<SERVICE>__FIELD` (`__` also separates nested tables) -> `--set key=value`
(dotted keys). Unknown keys and ill-typed values are errors that name the key. Secrets are never
config values: a config names the environment variable or file that holds one (`*_env`,
`*_file`), and `redacted()` hides anything that looks like a secret all the same.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

C = TypeVar("C")

SECRET_MARKERS = ("password", "passwd", "secret", "token", "apikey", "credential")


class ConfigError(ValueError):
    """A configuration value is unknown, missing or invalid. The message names the key."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class BusConfig:
    """How a service reaches Zenoh. Network details beyond these stay in Zenoh's own JSON5 file."""

    mode: Literal["client", "peer"] = "client"
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    listen: tuple[str, ...] = ()
    zenoh_config_file: str = ""  # JSON5; its settings apply first, the fields above override
    multicast_scouting: bool = False
    connect_timeout_ms: int = -1  # -1: wait for the router (start order does not matter)
    vehicle_id: str = "auv0"
    key_prefix: str = ""  # namespace for tests or several stacks on one router
    queue_depth: int = 1024  # queued inputs: samples kept before the oldest is dropped (and counted)

    def __post_init__(self) -> None:
        if self.queue_depth < 1:
            raise ConfigError("bus.queue_depth: must be >= 1")
        if self.mode == "client" and not self.connect:
            raise ConfigError("bus.connect: a client needs at least one endpoint")


@dataclasses.dataclass(frozen=True, kw_only=True)
class ServiceConfig:
    """Fields every service has. A service's config subclasses this."""

    bus: BusConfig = dataclasses.field(default_factory=BusConfig)
    clock: Literal["wall", "sim"] = "wall"
    metrics_port: int = -1  # -1: no endpoint; 0: pick a free port and log it
    metrics_host: str = "127.0.0.1"
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"
    watch_parent: bool = False  # exit when the launching process dies (set by `uvla up`)


def _coerce(path: str, tp: Any, value: Any) -> Any:
    origin = get_origin(tp)
    if origin is types.UnionType or origin is typing.Union:
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(path, a, value)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError("; ".join(errors))
    if origin is Literal:
        if value not in get_args(tp):
            raise ConfigError(f"{path}: {value!r} is not one of {list(get_args(tp))}")
        return value
    if origin is tuple:
        if isinstance(value, str):
            value = [v for v in value.split(",") if v] if value else []
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path}: expected a list, got {type(value).__name__}")
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(f"{path}[{i}]", args[0], v) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{path}: expected {len(args)} items, got {len(value)}")
        return tuple(_coerce(f"{path}[{i}]", a, v) for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{path}: expected a table")
        _, vt = get_args(tp)
        return {str(k): _coerce(f"{path}.{k}", vt, v) for k, v in value.items()}
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"{path}: expected a table, got {type(value).__name__}")
        return build(tp, value, path + ".")
    if tp is bool:
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "yes", "no"):
            return value.lower() in ("true", "1", "yes")
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, str):
            try:
                value = int(value)
            except ValueError:
                raise ConfigError(f"{path}: expected an integer, got {value!r}") from None
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, str):
            try:
                value = float(value)
            except ValueError:
                raise ConfigError(f"{path}: expected a number, got {value!r}") from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{path}: {value!r} is not finite")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        return value
    if tp is Any:
        return value
    raise ConfigError(f"{path}: unsupported config type {tp!r}")


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def build(cls: type[C], values: Mapping[str, Any], prefix: str = "") -> C:
    """A config object from a (nested) mapping; unknown keys and bad values raise ConfigError."""
    hints = _hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(values) - names)
    if unknown:
        raise ConfigError(f"unknown config key {prefix}{unknown[0]} (known: {', '.join(sorted(names))})")
    kwargs = {k: _coerce(prefix + k, hints[k], v) for k, v in values.items()}
    try:
        return cls(**kwargs)
    except TypeError as e:
        raise ConfigError(f"{prefix.rstrip('.') or cls.__name__}: {e}") from None
    except ConfigError as e:
        raise ConfigError(f"{prefix}{e}") from None


def _merge(base: dict[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in override.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _merge(dict(out[k]), v)
        else:
            out[k] = v
    return out


def _set_dotted(d: dict[str, Any], dotted: str, value: Any) -> None:
    parts = [p for p in dotted.split(".") if p]
    if not parts:
        raise ConfigError(f"empty config key in {dotted!r}")
    cur = d
    for p in parts[:-1]:
        cur = cur.setdefault(p, {})
        if not isinstance(cur, dict):
            raise ConfigError(f"{dotted}: {p} is not a table")
    cur[parts[-1]] = value


def parse_value(text: str) -> Any:
    """A value from the environment or --set: TOML/JSON syntax where it parses, else the string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        pass
    try:
        return json.loads(text)
    except ValueError:
        return text


def load(
    cls: type[C],
    service: str,
    *,
    file: str | Path | None = None,
    env: Mapping[str, str] | None = None,
    overrides: tuple[str, ...] | list[str] = (),
) -> C:
    """Resolve `cls` for `service` from the four layers (see the module docstring)."""
    return build(cls, layered(service, file=file, env=env, overrides=overrides))


def layered(
    service: str,
    *,
    file: str | Path | None = None,
    env: Mapping[str, str] | None = None,
    overrides: tuple[str, ...] | list[str] = (),
) -> dict[str, Any]:
    """The file, environment and `--set` layers merged, before defaults and validation."""
    layered: dict[str, Any] = {}
    if file:
        path = Path(file)
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ConfigError(f"config file not found: {path}") from None
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"config file {path}: {e}") from None
        layered = _merge(layered, data[service] if isinstance(data.get(service), dict) else data)
    prefix = f"UVLA_{service.upper()}__"
    for k, v in sorted((env or {}).items()):
        if k.startswith(prefix):
            dotted = ".".join(p.lower() for p in k[len(prefix) :].split("__"))
            _set_dotted(layered, dotted, parse_value(v))
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set expects key=value, got {item!r}")
        k, v = item.split("=", 1)
        _set_dotted(layered, k.strip(), parse_value(v.strip()))
    return layered


def named_env_vars(values: Mapping[str, Any]) -> set[str]:
    """The environment variables a (layered) config names for its secrets: the values of `*_env` keys."""
    out: set[str] = set()
    for k, v in values.items():
        if isinstance(v, Mapping):
            out |= named_env_vars(v)
        elif k.endswith("_env") and isinstance(v, str) and v:
            out.add(v)
    return out


def is_secret_name(name: str) -> bool:
    n = name.lower()
    if n.endswith("_env") or n.endswith("_file"):
        return False  # the *name* of a variable or file is not the secret itself
    # Whole name parts, so `max_tokens` is not a secret but `api_key` and `auth_token` are.
    parts = set(n.replace("-", "_").split("_"))
    return "api_key" in n or bool(parts & set(SECRET_MARKERS))


def redacted(cfg: Any) -> dict[str, Any]:
    """The config as a plain dict for logging, with secret-looking fields replaced."""

    def conv(obj: Any) -> Any:
        if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
            return {
                f.name: (
                    "***" if is_secret_name(f.name) and getattr(obj, f.name) else conv(getattr(obj, f.name))
                )
                for f in dataclasses.fields(obj)
            }
        if isinstance(obj, (list, tuple)):
            return [conv(x) for x in obj]
        if isinstance(obj, dict):
            return {k: ("***" if is_secret_name(str(k)) else conv(v)) for k, v in obj.items()}
        return obj

    out: dict[str, Any] = conv(cfg)
    return out


def read_secret(env_var: str, file: str, env: Mapping[str, str]) -> str:
    """A secret from the named environment variable, else from the file; '' if neither is set."""
    if env_var and env.get(env_var):
        return env[env_var].strip()
    if file:
        try:
            return Path(file).read_text().strip()
        except OSError as e:
            raise ConfigError(f"secret file {file}: {e.strerror}") from None
    return ""
