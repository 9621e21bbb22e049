"""Every config under deploy/ names only lockstep participants that exist (shared/lockstep.py).

A typo in a participant name used to stall the simulator until its hold timeout (300 s). The
fields are typed `Participant` / `OptionalParticipant`, so loading turns a typo into a
ConfigError naming the key; this test loads every deploy TOML through its service's config
class and also checks, by name, fields of services not typed yet (the cerebellum's).
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from pathlib import Path
from typing import Any

import pytest

from services.launcher.stack import CONFIG_CLASSES, config_class
from shared.config import ConfigError, load
from shared.lockstep import PARTICIPANTS

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
SERVICES = {m.rsplit(".", 1)[-1]: m for m in CONFIG_CLASSES}
PARTICIPANT_FIELDS = {
    "participant",
    "link_participant",
    "start_held_by",
    "hold_on_done",
    "hand_over_up",
    "hand_over_down",
}
NAMES = set(PARTICIPANTS) | {""}


def service_tables() -> list[tuple[Path, str]]:
    out = []
    for path in sorted(DEPLOY.rglob("*.toml")):
        data = tomllib.loads(path.read_text())
        out += [(path, name) for name in data if name in SERVICES and isinstance(data[name], dict)]
    return out


def participant_values(cfg: Any, prefix: str = "") -> list[tuple[str, str]]:
    """(dotted key, name) for every participant-naming field, nested configs included."""
    out: list[tuple[str, str]] = []
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            out += participant_values(v, f"{prefix}{f.name}.")
        elif f.name in PARTICIPANT_FIELDS:
            out += [(prefix + f.name, x) for x in (v if isinstance(v, tuple) else (v,))]
    return out


TABLES = service_tables()


def test_the_deploy_tree_has_service_configs() -> None:
    names = {n for _, n in TABLES}
    assert {"sim", "mpc", "link_emu", "brain_gateway", "cerebellum"} <= names
    assert len(TABLES) >= 20


@pytest.mark.parametrize(("path", "service"), TABLES, ids=[f"{p.relative_to(DEPLOY)}:{n}" for p, n in TABLES])
def test_every_deploy_config_loads_and_names_real_participants(path: Path, service: str) -> None:
    cls = config_class(SERVICES[service])
    assert cls is not None
    cfg = load(cls, service, file=path, env={})  # a bad Literal (a typed participant) raises here
    for key, name in participant_values(cfg):
        assert name in NAMES, f"{path.relative_to(DEPLOY)}: {service}.{key} = {name!r} is not a participant"


def test_the_local_stack_hands_the_clock_to_whoever_takes_it() -> None:
    """The hand-overs must meet: whom one service holds for is who another releases as."""
    local = DEPLOY / "local"
    cfg: dict[str, Any] = {}
    for s in ("sim", "mpc", "link_emu", "brain_gateway", "cerebellum"):
        cls = config_class(SERVICES[s])
        assert cls is not None
        cfg[s] = load(cls, s, file=local / f"{s}.toml", env={})
    thinker, link, gateway = cfg["cerebellum"].participant, cfg["link_emu"].participant, cfg["brain_gateway"]
    assert set(cfg["sim"].start_held_by) == {thinker}
    assert cfg["mpc"].hold_on_done == thinker
    assert cfg["cerebellum"].link_participant == link == gateway.link_participant
    assert cfg["link_emu"].hand_over_up == gateway.participant
    assert cfg["link_emu"].hand_over_down == thinker


TYPED = [
    ("sim", "start_held_by", '["cerebelum"]'),
    ("mpc", "hold_on_done", '"cerebelum"'),
    ("link_emu", "participant", '"link"'),
    ("link_emu", "hand_over_up", '"brain-gateway"'),
    ("link_emu", "hand_over_down", '"Cerebellum"'),
    ("brain_gateway", "participant", '"gateway"'),
    ("brain_gateway", "link_participant", '"link_emulator"'),
]


@pytest.mark.parametrize(("service", "key", "value"), TYPED)
def test_a_participant_typo_is_a_config_error_naming_the_key(service: str, key: str, value: str) -> None:
    cls = config_class(SERVICES[service])
    assert cls is not None
    hint = typing.get_type_hints(cls)[key]
    assert "cerebellum" in str(hint)  # typed from shared.lockstep, not a bare str
    with pytest.raises(ConfigError, match=key):
        load(cls, service, file=DEPLOY / "local" / f"{service}.toml", env={}, overrides=[f"{key}={value}"])
