"""`uvla up` with real processes over a real router: readiness, exchange, restart, clean stop."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from services.launcher.stack import StackError, parse_stack
from tests.support import REPO, free_port, unique_prefix

pytestmark = pytest.mark.integration


class Up:
    """`uvla up` as a child process whose output is collected line by line."""

    def __init__(self, *args: str) -> None:
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.prefix = unique_prefix()
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "services.cli",
                "up",
                "--listen",
                self.endpoint,
                "--prefix",
                self.prefix,
                *args,
            ],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.rstrip())
                self._cond.notify_all()

    def wait_for(self, pattern: str, timeout_s: float = 60.0, start: int = 0) -> re.Match[str]:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for line in self.lines[start:]:
                    m = re.search(pattern, line)
                    if m:
                        return m
                left = deadline - time.monotonic()
                if left <= 0 or self.proc.poll() is not None:
                    raise AssertionError(f"no line matching {pattern!r}:\n" + "\n".join(self.lines[-40:]))
                self._cond.wait(min(left, 0.2))

    def ping(self, count: int = 5) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [
                sys.executable,
                "-m",
                "services.cli",
                "ping",
                "--connect",
                self.endpoint,
                "--prefix",
                self.prefix,
                "--count",
                str(count),
                "--interval",
                "0.02",
            ],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=60,
        )

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        self._reader.join(5)
        if self.proc.stdout:
            self.proc.stdout.close()


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is gone for our purpose only once reaped; check its state.
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def test_up_exchange_restart_and_clean_stop() -> None:
    up = Up("--stack", "tests/data/diag_stack.toml")
    try:
        first_pid = int(up.wait_for(r"diag started \(pid (\d+)\)").group(1))
        up.wait_for("stack ready")
        r = up.ping()
        assert r.returncode == 0, r.stdout + r.stderr
        assert "5/5 answered" in r.stdout

        mark = len(up.lines)
        os.kill(first_pid, signal.SIGKILL)
        up.wait_for(r"diag exited with code -9; restarting", start=mark)
        second_pid = int(up.wait_for(r"diag started \(pid (\d+)\)", start=mark).group(1))
        up.wait_for("diag ready", start=mark)
        assert second_pid != first_pid
        r = up.ping()
        assert r.returncode == 0, r.stdout + r.stderr

        up.proc.send_signal(signal.SIGINT)
        assert up.proc.wait(30) == 0
        up.wait_for("stopped")
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and alive(second_pid):
            time.sleep(0.1)
        assert not alive(first_pid) and not alive(second_pid)
        # Nothing listens on the router's port any more.
        with socket.socket() as s:
            assert s.connect_ex(("127.0.0.1", up.port)) != 0
    finally:
        up.close()


def test_up_reports_a_bad_stack_file(tmp_path: Path) -> None:
    bad = tmp_path / "stack.toml"
    bad.write_text('[services.x]\nmodule = "services.diag"\nafter = ["nope"]\n')
    r = subprocess.run(
        [sys.executable, "-m", "services.cli", "up", "--stack", str(bad)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "unknown service 'nope'" in r.stderr


def test_stack_validation() -> None:
    with pytest.raises(StackError, match="module"):
        parse_stack({"services": {"a": {}}})
    with pytest.raises(StackError, match="cycle"):
        parse_stack(
            {"services": {"a": {"module": "m", "after": ["b"]}, "b": {"module": "m", "after": ["a"]}}}
        )
    with pytest.raises(StackError, match="unknown field"):
        parse_stack({"services": {"a": {"module": "m", "colour": 1}}})
    s = parse_stack({"services": {"a": {"module": "m"}, "b": {"module": "m", "after": ["a"]}}})
    assert [[x.name for x in layer] for layer in s.start_order()] == [["a"], ["b"]]
    assert s.select(without=["a"]).services[0].after == ()


def test_a_service_gets_only_the_environment_it_needs(tmp_path: Path) -> None:
    from services.launcher.supervisor import child_env

    environ = {
        "PATH": "/usr/bin",
        "HOME": "/root",
        "LC_ALL": "C.UTF-8",
        "UVLA_VLM_API_KEY": "sk-default",
        "DASHSCOPE_API_KEY": "sk-cloud",
        "VLLM_KEY": "sk-local",
        "AWS_SECRET_ACCESS_KEY": "x",
        "UVLA_SIM__SEED": "3",
        "UVLA_CEREBELLUM__VLM__API_KEY_ENV": "VLLM_KEY",
        "HTTPS_PROXY": "http://p:3128",
    }
    cfg = tmp_path / "gw.toml"
    cfg.write_text('[brain_gateway.vlm]\napi_key_env = "DASHSCOPE_API_KEY"\n')
    base = {"PATH": "/usr/bin", "HOME": "/root", "LC_ALL": "C.UTF-8"}
    assert child_env("sim", None, [], environ) == {**base, "UVLA_SIM__SEED": "3"}
    assert child_env("brain_gateway", cfg, [], environ, ("HTTPS_PROXY",)) == {
        **base,
        "DASHSCOPE_API_KEY": "sk-cloud",
        "HTTPS_PROXY": "http://p:3128",
    }
    # The name can come from any layer: here the environment, or --set.
    assert child_env("cerebellum", None, [], environ) == {
        **base,
        "UVLA_CEREBELLUM__VLM__API_KEY_ENV": "VLLM_KEY",
        "VLLM_KEY": "sk-local",
    }
    assert (
        child_env("mpc", None, ['vlm.api_key_env="DASHSCOPE_API_KEY"'], environ)["DASHSCOPE_API_KEY"]
        == "sk-cloud"
    )
    bad = tmp_path / "bad.toml"
    bad.write_text("not toml [")
    assert child_env("sim", bad, [], environ) == {
        **base,
        "UVLA_SIM__SEED": "3",
    }  # the service reports the bad file


def _environ_of(pid: int) -> dict[str, str]:
    raw = Path(f"/proc/{pid}/environ").read_bytes()
    return dict(item.split("=", 1) for item in raw.decode(errors="replace").split("\0") if "=" in item)


def test_the_launched_processes_carry_only_their_own_keys(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    import io

    from services.launcher.stack import load_stack
    from services.launcher.supervisor import Launcher, LaunchOptions

    monkeypatch.setenv("DASHSCOPE_API_KEY", "sk-SENTINEL-cloud")
    monkeypatch.setenv("UVLA_VLM_API_KEY", "sk-SENTINEL-default")  # named by no config: goes nowhere
    monkeypatch.setenv("UVLA_ENHANCE__LOG_LEVEL", "INFO")
    stack = load_stack().select(only=["heuristic_vlm", "brain_gateway", "enhance"])
    opts = LaunchOptions(
        key_prefix=unique_prefix(),
        router_listen="tcp/127.0.0.1:0",
        log_format="quiet",
        overrides={
            "heuristic_vlm": [f"port={free_port()}"],
            "brain_gateway": ['vlm.api_key_env="DASHSCOPE_API_KEY"'],
        },
    )
    launcher = Launcher(stack, opts, out=io.StringIO())
    try:
        launcher.start()
        envs = {name: _environ_of(pid) for name, pid in launcher.pids().items()}
    finally:
        launcher.stop()
    assert set(envs) == {"router", "heuristic_vlm", "brain_gateway", "enhance"}
    holders = {name for name, env in envs.items() if any(v.startswith("sk-SENTINEL") for v in env.values())}
    assert holders == {"brain_gateway"} and envs["brain_gateway"]["DASHSCOPE_API_KEY"] == "sk-SENTINEL-cloud"
    assert envs["enhance"].get("UVLA_ENHANCE__LOG_LEVEL") == "INFO"
    assert not any("UVLA_ENHANCE__LOG_LEVEL" in envs[n] for n in ("router", "heuristic_vlm", "brain_gateway"))


def test_no_bearer_token_goes_to_the_model_server_unless_a_key_is_configured() -> None:
    from typing import Any

    from services.heuristic_vlm.app import App
    from services.heuristic_vlm.service import HttpServer
    from shared.vlm.client import VlmClient
    from shared.vlm.config import VlmConfig

    seen: list[str | None] = []
    app = App()

    def recording(environ: dict[str, Any], start_response: Any) -> Any:
        seen.append(environ.get("HTTP_AUTHORIZATION"))
        return app(environ, start_response)

    server = HttpServer(recording, "127.0.0.1", 0)  # type: ignore[arg-type]
    env = {"UVLA_VLM_API_KEY": "sk-SENTINEL", "OPENAI_API_KEY": "sk-SENTINEL"}
    try:
        with VlmClient(VlmConfig(base_url=server.base_url), env=env) as c:
            c.chat("plain chat", "hello")
        with VlmClient(VlmConfig(base_url=server.base_url, api_key_env="UVLA_VLM_API_KEY"), env=env) as c:
            c.chat("plain chat", "hello")
    finally:
        server.close()
    assert seen == [None, "Bearer sk-SENTINEL"]
