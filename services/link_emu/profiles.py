"""Link profiles: the built-in presets (profiles/*.toml) and custom profile files.

A profile file is TOML with the fields of `LinkProfile` at the top level and a `[loss]` table
(see profiles/acoustic_psk_mid.toml). `base = "<preset>"` starts from a preset and overrides only
the fields given. An unknown field, a wrong type or a negative rate is a ConfigError naming it.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from services.link_emu.shaper import LinkProfile
from shared.config import ConfigError, build

PROFILE_DIR = Path(__file__).resolve().parent / "profiles"
PRESETS = (
    "acoustic_m64",
    "acoustic_fsk80",
    "acoustic_psk_mid",
    "acoustic_psk_high",
    "iridium_sbd",
    "surface_wifi",
    "tether",
    "none",
)


def _read(path: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(path.read_text())
    except OSError as e:
        raise ConfigError(f"cannot read link profile {path}: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"link profile {path}: {e}") from None


def _merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else v
    return out


def parse_profile(data: Mapping[str, Any], source: str, default_name: str = "") -> LinkProfile:
    values = dict(data)
    base = values.pop("base", None)
    if base is not None:
        if not isinstance(base, str) or base not in PRESETS:
            raise ConfigError(
                f"link profile {source}: base must be one of {', '.join(PRESETS)}, got {base!r}"
            )
        inherited = {
            k: v for k, v in _read(PROFILE_DIR / f"{base}.toml").items() if k not in ("name", "description")
        }
        values = _merge(inherited, values)
    values.setdefault("name", default_name)
    try:
        return build(LinkProfile, values)
    except ConfigError as e:
        raise ConfigError(f"link profile {source}: {e}") from None


def load_profile(name_or_path: str) -> LinkProfile:
    """A preset by name (`acoustic_m64`) or a custom profile by path to a TOML file."""
    if name_or_path in PRESETS:
        path = PROFILE_DIR / f"{name_or_path}.toml"
        return parse_profile(_read(path), name_or_path, name_or_path)
    path = Path(name_or_path)
    if path.suffix != ".toml" and not path.exists():
        raise ConfigError(
            f"unknown link profile {name_or_path!r} (presets: {', '.join(PRESETS)}, or a .toml path)"
        )
    return parse_profile(_read(path), str(path), path.stem)


def load_presets() -> dict[str, LinkProfile]:
    return {name: load_profile(name) for name in PRESETS}
