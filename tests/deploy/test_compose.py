"""The compose files, checked by what can run without a container engine: the Compose schema of
the installed docker-compose, `docker-compose config`, and the repo's own entry points with the
configs and environment the containers would get."""

from __future__ import annotations

import contextlib
import io
import json
import re
from pathlib import Path
from typing import Any

import jsonschema
import pytest
import yaml
import zenoh

from tests.deploy.compose_support import (
    COMPOSE_FILES,
    DEPLOY,
    compose_schema,
    console_scripts,
    container_to_host,
    env_of,
    is_uvla,
    resolved,
)
from tests.deploy.conftest import make_secrets
from tests.support import REPO


@pytest.fixture(scope="module")
def secrets_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_secrets(tmp_path_factory.mktemp("compose") / "secrets", 7447, 7447).deployed


@pytest.fixture(scope="module")
def stacks(secrets_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    """Each compose file as docker-compose resolves it, plus the gpu and cloud settings."""
    key_file = tmp_path_factory.mktemp("cloud") / "dashscope.env"
    key_file.write_text("DASHSCOPE_API_KEY=sk-test-not-a-key\n")
    env = {"UVLA_SECRETS_DIR": str(secrets_dir)}
    out = {name: resolved(path, env=env) for name, path in COMPOSE_FILES.items()}
    out["full+gpu"] = resolved(COMPOSE_FILES["full"], env_file=DEPLOY / "gpu.env")
    cloud_env = {**env, "UVLA_BRAIN_SECRETS_ENV": str(key_file)}
    out["full+cloud"] = resolved(COMPOSE_FILES["full"], env_file=DEPLOY / "cloud.env", env=cloud_env)
    out["shore+cloud"] = resolved(COMPOSE_FILES["shore"], env_file=DEPLOY / "cloud.env", env=cloud_env)
    return out


@pytest.mark.parametrize("name", sorted(COMPOSE_FILES))
def test_compose_file_matches_the_compose_schema(name: str) -> None:
    # The schema declares draft 2019-09 (spelled with a trailing '#', which jsonschema does not
    # look up by itself).
    validator = jsonschema.Draft201909Validator(compose_schema())
    doc = yaml.safe_load(COMPOSE_FILES[name].read_text())
    validator.validate(doc)
    # The validator is real: a typo in a service key is caught.
    broken = json.loads(json.dumps(doc))
    next(iter(broken["services"].values()))["comand"] = ["x"]
    with pytest.raises(jsonschema.ValidationError):
        validator.validate(broken)


def test_every_uvla_service_command_is_an_installed_console_script(stacks: dict[str, dict[str, Any]]) -> None:
    scripts = console_scripts()
    seen = set()
    for stack_name, stack in stacks.items():
        for name, svc in stack["services"].items():
            if not is_uvla(svc):
                continue
            cmd = svc["command"]
            assert isinstance(cmd, list) and cmd, f"{stack_name}/{name}: command must be an exec list"
            assert cmd[0] in scripts, (
                f"{stack_name}/{name}: {cmd[0]!r} is not a console script ({sorted(scripts)})"
            )
            assert cmd[0] == name, f"{stack_name}/{name}: service and console script should share a name"
            seen.add(cmd[0])
    assert seen >= {
        "sim",
        "camera",
        "enhance",
        "mpc",
        "cerebellum",
        "brain_gateway",
        "heuristic_vlm",
        "link_emu",
        "recorder",
        "diag",
    }


def _print_config(script: str, argv: list[str], env: dict[str, str], monkeypatch: pytest.MonkeyPatch) -> dict:
    """The service's own `--print-config`, in this process, with the container's UVLA_* environment."""
    import importlib

    mod_name, fn_name = console_scripts()[script].split(":")
    main = getattr(importlib.import_module(mod_name), fn_name)
    with monkeypatch.context() as m:
        for k in [k for k in __import__("os").environ if k.startswith("UVLA_")]:
            m.delenv(k)
        for k, v in env.items():
            m.setenv(k, v)
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            code = main([*argv, "--print-config"])
    assert code == 0, f"{script} {argv}: exit {code}"
    return json.loads(buf.getvalue())  # type: ignore[no-any-return]


def test_every_service_accepts_its_mounted_config_and_environment(
    stacks: dict[str, dict[str, Any]], monkeypatch: pytest.MonkeyPatch
) -> None:
    configs: dict[str, dict[str, dict]] = {}
    for stack_name, stack in stacks.items():
        for name, svc in stack["services"].items():
            if not is_uvla(svc):
                continue
            cmd, env = svc["command"], env_of(svc)
            argv = list(cmd[1:])
            i = argv.index("--config")
            host = container_to_host(svc, argv[i + 1])
            assert host is not None and host.is_file(), f"{stack_name}/{name}: {argv[i + 1]} is not mounted"
            argv[i + 1] = str(host)
            cfg = _print_config(cmd[0], argv, env, monkeypatch)
            assert cfg["metrics_host"] == "0.0.0.0", f"{stack_name}/{name}: metrics only on loopback"
            hc = svc["healthcheck"]["test"]
            assert hc[1:] == ["uvla-healthcheck", name, str(cfg["metrics_port"])], (
                f"{stack_name}/{name}: {hc}"
            )
            # Zenoh client files named by the environment exist (generated by make_certs.sh) and parse.
            for k, v in env.items():
                if k.endswith("ZENOH_CONFIG_FILE"):
                    zhost = container_to_host(svc, v)
                    assert zhost is not None and zhost.is_file(), f"{stack_name}/{name}: {v} missing"
                    zenoh.Config.from_file(str(zhost))
            configs.setdefault(stack_name, {})[name] = cfg
            if stack_name == "full+gpu" and name == "cerebellum":
                assert cfg["vlm"]["base_url"] == "http://vllm:8000/v1"
                assert cfg["vlm"]["model"] == "Qwen/Qwen2.5-VL-7B-Instruct"
            if stack_name.endswith("+cloud") and name == "brain_gateway":
                assert cfg["vlm"]["base_url"] == "https://dashscope-intl.aliyuncs.com/compatible-mode/v1"
                assert cfg["vlm"]["model"] == "qvq-max"
                assert cfg["vlm"]["api_key_env"] == "DASHSCOPE_API_KEY"
                assert env["DASHSCOPE_API_KEY"] == "sk-test-not-a-key"  # from the env file outside the repo
    # The model clients reach the embedded model server where it listens.
    for stack_name, cfgs in configs.items():
        vlm = cfgs.get("heuristic_vlm")
        if vlm is None:
            continue
        assert vlm["host"] == "0.0.0.0", stack_name
        for client in ("cerebellum", "brain_gateway"):
            url = cfgs.get(client, {}).get("vlm", {}).get("base_url", "")
            if url.startswith("http://heuristic_vlm"):
                assert url == f"http://heuristic_vlm:{vlm['port']}/v1", (stack_name, client)
    assert len(configs) == 6 and sum(len(c) for c in configs.values()) >= 30


def test_gpu_profile_adds_vllm_with_a_gpu_reservation(stacks: dict[str, dict[str, Any]]) -> None:
    for stack_name in ("full", "vehicle"):
        vllm = stacks[stack_name]["services"]["vllm"]
        assert vllm["profiles"] == ["gpu"]
        assert "Qwen/Qwen2.5-VL-7B-Instruct" in vllm["command"]
        assert vllm["image"].startswith("vllm/vllm-openai")
        devices = vllm["deploy"]["resources"]["reservations"]["devices"]
        assert any("gpu" in d["capabilities"] for d in devices)
    # Without the gpu setting the cerebellum uses the embedded model server.
    cfg_env = env_of(stacks["full"]["services"]["cerebellum"])
    assert cfg_env["UVLA_CEREBELLUM__VLM__BASE_URL"] == "http://heuristic_vlm:8100/v1"


def test_every_mounted_file_exists(stacks: dict[str, dict[str, Any]]) -> None:
    for stack_name, stack in stacks.items():
        for name, svc in stack["services"].items():
            for vol in svc.get("volumes", []):
                src = vol.split(":")[0] if isinstance(vol, str) else vol.get("source", "")
                kind = (
                    vol.get("type")
                    if isinstance(vol, dict)
                    else ("bind" if src.startswith("/") else "volume")
                )
                if kind == "bind":
                    assert Path(src).exists(), f"{stack_name}/{name} mounts missing {src}"
            for f in svc.get("env_file", []) or []:
                assert Path(f).is_file(), f"{stack_name}/{name}: env file {f} missing"


def test_router_services_mount_a_config_that_a_zenoh_router_accepts(
    stacks: dict[str, dict[str, Any]],
) -> None:
    for stack_name, stack in stacks.items():
        routers = [
            (n, s)
            for n, s in stack["services"].items()
            if str(s.get("image", "")).startswith("eclipse/zenoh")
        ]
        assert len(routers) == 1, stack_name
        name, svc = routers[0]
        assert svc["image"].split(":")[1].startswith("1.10"), "router image must match the zenoh wheel (1.10)"
        cmd = svc["command"]
        assert cmd[0] == "-c", "the image's entrypoint is zenohd: the command holds its arguments only"
        host = container_to_host(svc, cmd[1])
        assert host is not None and host.is_file()
        zenoh.Config.from_file(str(host))


def _dockerignore_patterns() -> list[tuple[bool, re.Pattern[str]]]:
    out = []
    for line in (REPO / ".dockerignore").read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        neg = line.startswith("!")
        pat = line[1:] if neg else line
        rx = ""
        i = 0
        while i < len(pat):
            if pat.startswith("**/", i):
                rx, i = rx + "(?:.*/)?", i + 3
            elif pat.startswith("**", i):
                rx, i = rx + ".*", i + 2
            elif pat[i] == "*":
                rx, i = rx + "[^/]*", i + 1
            elif pat[i] == "?":
                rx, i = rx + "[^/]", i + 1
            else:
                rx, i = rx + re.escape(pat[i]), i + 1
        out.append((neg, re.compile(rx + "(?:/.*)?$")))  # a pattern also covers what is below a match
    return out


def _in_context(rel: str, patterns: list[tuple[bool, re.Pattern[str]]]) -> bool:
    included = True
    for neg, rx in patterns:  # Docker: the last matching line wins
        if rx.match(rel):
            included = neg
    return included


def test_the_build_context_holds_what_the_dockerfile_copies() -> None:
    patterns = _dockerignore_patterns()
    dockerfile = (REPO / "docker" / "Dockerfile").read_text()
    copies = [line.split()[1:] for line in dockerfile.splitlines() if line.startswith("COPY ")]
    assert copies
    for args in copies:
        if any(a.startswith("--from") for a in args):
            continue
        for src in args[:-1]:
            path = REPO / src
            assert path.exists(), f"COPY {src}: not in the repo"
            files = [path] if path.is_file() else [p for p in path.rglob("*") if p.is_file()]
            kept = [f for f in files if _in_context(str(f.relative_to(REPO)), patterns)]
            assert kept, f"COPY {src}: .dockerignore leaves nothing of it in the context"
            for f in files:
                rel = str(f.relative_to(REPO))
                if f.suffix in (".py", ".toml", ".json") and "__pycache__" not in rel:
                    assert _in_context(rel, patterns), f"{rel} is copied but excluded by .dockerignore"
    # The context stays small: tests, outputs and secrets are not sent to the daemon.
    for rel in ("tests/conftest.py", "deploy/secrets/ca.key", "out/x.mcap", ".venv/bin/python"):
        assert not _in_context(rel, patterns), rel
    assert "USER 10001" in dockerfile and "tini" in dockerfile
    assert dockerfile.count("FROM ") >= 2, "multi-stage build"


def test_each_container_mounts_only_its_own_credentials(
    stacks: dict[str, dict[str, Any]], secrets_dir: Path
) -> None:
    """A compromised service must not be able to act as another one: each container sees its own
    bundle from make_certs.sh (the router its own), never the whole folder, never the CA."""
    checked = 0
    for stack_name in ("vehicle", "shore", "shore+cloud"):
        side = "shore" if stack_name.startswith("shore") else "vehicle"
        for name, svc in stacks[stack_name]["services"].items():
            mounted = set()
            for vol in svc.get("volumes", []):
                src = Path(vol.split(":")[0] if isinstance(vol, str) else vol.get("source", ""))
                if src == secrets_dir or secrets_dir in src.parents or src in secrets_dir.parents:
                    mounted.add(src)
            if str(svc.get("image", "")).startswith("eclipse/zenoh"):
                want = {secrets_dir / side / "router"}
            elif is_uvla(svc):
                want = {secrets_dir / side / name} | (
                    {secrets_dir / "shore" / "link_emu"} if name == "link_emu" else set()
                )
            else:
                want = set()
            assert mounted == want, (
                f"{stack_name}/{name} mounts {sorted(map(str, mounted))}, not {sorted(map(str, want))}"
            )
            for p in mounted:
                assert p.is_dir() and not list(p.glob("ca.key")), p
            checked += bool(want)
    assert checked >= 14


def test_the_api_key_reaches_the_gateway_alone(stacks: dict[str, dict[str, Any]]) -> None:
    for stack_name in ("full+cloud", "shore+cloud"):
        holders = {
            name
            for name, svc in stacks[stack_name]["services"].items()
            if svc.get("env_file") or "DASHSCOPE_API_KEY" in env_of(svc)
        }
        assert holders == {"brain_gateway"}, (stack_name, holders)
