"""Config layers, errors that name the key, and secrets that never reach a log."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from shared.config import BusConfig, ConfigError, ServiceConfig, is_secret_name, load, read_secret, redacted


@dataclasses.dataclass(frozen=True, kw_only=True)
class Inner:
    base_url: str = "http://x"
    api_key: str = ""
    api_key_env: str = "KEY"
    max_tokens: int = 10


@dataclasses.dataclass(frozen=True, kw_only=True)
class Demo(ServiceConfig):
    rate_hz: float = 10.0
    mode: str = "a"
    inner: Inner = dataclasses.field(default_factory=Inner)


def test_layers_in_order(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text('[demo]\nrate_hz = 20.0\nmode = "file"\n[demo.inner]\nmax_tokens = 5\n')
    env = {"UVLA_DEMO__MODE": "env", "UVLA_DEMO__INNER__MAX_TOKENS": "7", "UVLA_OTHER__MODE": "x"}
    cfg = load(Demo, "demo", file=f, env=env, overrides=["rate_hz=30"])
    assert (cfg.rate_hz, cfg.mode, cfg.inner.max_tokens) == (30.0, "env", 7)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["colour=1"], "unknown config key colour"),
        (["inner.colour=1"], "unknown config key inner.colour"),
        (["rate_hz=fast"], "rate_hz: expected a number"),
        (["rate_hz=nan"], "rate_hz"),
        (["bus.queue_depth=0"], "queue_depth"),
        (["clock=moon"], "clock"),
        (["noequals"], "key=value"),
    ],
)
def test_errors_name_the_key(overrides: list[str], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load(Demo, "demo", overrides=overrides)


def test_missing_and_broken_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        load(Demo, "demo", file=tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("rate_hz = = 1")
    with pytest.raises(ConfigError, match="bad.toml"):
        load(Demo, "demo", file=bad)


def test_secrets_are_redacted_and_read_from_env_or_file(tmp_path: Path) -> None:
    cfg = Demo(inner=Inner(api_key="sk-SENTINEL"))
    text = str(redacted(cfg))
    assert "sk-SENTINEL" not in text and "'max_tokens': 10" in text and "'api_key_env': 'KEY'" in text
    assert is_secret_name("password") and not is_secret_name("max_tokens")
    secret = tmp_path / "key"
    secret.write_text("from-file\n")
    assert read_secret("KEY", str(secret), {"KEY": "from-env"}) == "from-env"
    assert read_secret("KEY", str(secret), {}) == "from-file"
    assert read_secret("", "", {}) == ""
    with pytest.raises(ConfigError, match="secret file"):
        read_secret("", str(tmp_path / "missing"), {})


def test_bus_config_validation() -> None:
    with pytest.raises(ConfigError):
        BusConfig(mode="client", connect=())
