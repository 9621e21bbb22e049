"""`uvla`'s command line as an operator meets it: every option explains itself, `--help` and
`--version` work everywhere, and bad input is exit 2 with a clear message and nothing written."""

from __future__ import annotations

import argparse
import contextlib
import io
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from services.cli import COMMANDS, main
from shared.runtime import EXIT_CONFIG, EXIT_OK
from tests.support import REPO, free_port


class _Captured(Exception):
    def __init__(self, parser: argparse.ArgumentParser) -> None:
        self.parser = parser


def parser_of(argv: list[str], monkeypatch: pytest.MonkeyPatch) -> argparse.ArgumentParser:
    """The parser a command builds, caught when it is about to parse (nothing runs)."""

    def capture(self: argparse.ArgumentParser, *a: object, **k: object) -> None:
        raise _Captured(self)

    with monkeypatch.context() as m:
        m.setattr(argparse.ArgumentParser, "parse_args", capture)
        with pytest.raises(_Captured) as e:
            main(argv)
    return e.value.parser


COMMAND_LINES = [[c] for c in COMMANDS if c != "bench"] + [["bench", "success"]]


@pytest.mark.parametrize("argv", COMMAND_LINES, ids=" ".join)
def test_every_option_has_help_text(argv: list[str], monkeypatch: pytest.MonkeyPatch) -> None:
    parser = parser_of(argv, monkeypatch)
    silent = [
        "/".join(a.option_strings) or a.dest
        for a in parser._actions
        if a.help in (None, "") and not isinstance(a, argparse._HelpAction)
    ]
    assert not silent, f"uvla {' '.join(argv)}: options without help text: {silent}"
    assert parser.description, f"uvla {' '.join(argv)} has no description"


def run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as e:  # argparse's --help and usage errors
            code = int(e.code or 0)
    return code, out.getvalue(), err.getvalue()


@pytest.mark.parametrize(
    "argv",
    [
        ["--help"],
        ["bench", "--help"],
        ["bench", "-h"],
        ["bench", "success", "--help"],
        ["mission", "--help"],
        ["replay", "--help"],
    ],
    ids=" ".join,
)
def test_help_exits_0_and_says_how(argv: list[str]) -> None:
    code, out, _ = run(argv)
    assert code == EXIT_OK and "usage" in out.lower()


def test_version() -> None:
    version = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"]
    for flag in ("--version", "-V"):
        code, out, _ = run([flag])
        assert code == EXIT_OK and out.strip() == f"uvla {version}"


def test_bench_without_a_benchmark_is_a_usage_error() -> None:
    for argv in (["bench"], ["bench", "speed"]):
        code, _, err = run(argv)
        assert code == EXIT_CONFIG and "uvla bench success" in err


def test_replay_of_a_file_that_is_not_mcap_is_an_error_and_writes_nothing(tmp_path: Path) -> None:
    for name, data in (("notes.mcap", b"just some text, not a recording\n"), ("empty.mcap", b"")):
        bogus = tmp_path / name
        bogus.write_bytes(data)
        out = tmp_path / f"report-{name}"
        code, stdout, err = run(["replay", str(bogus), "--out", str(out)])
        assert code == EXIT_CONFIG, (name, stdout, err)
        assert "not an MCAP recording" in err and str(bogus) in err
        assert not out.exists() and not (tmp_path / "replay").exists()
        assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("report")) == []


def test_replay_of_an_mcap_without_messages_is_an_error(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "empty.mcap"
    with path.open("wb") as fh:
        w = Writer(fh)
        w.start()
        w.finish()
    code, _, err = run(["replay", str(path)])
    assert code == EXIT_CONFIG and "holds no messages" in err
    assert not (tmp_path / "replay").exists()


def test_an_unreachable_model_endpoint_is_reported_before_the_mission_starts(tmp_path: Path) -> None:
    dead = f"http://127.0.0.1:{free_port()}/v1"  # nothing listens there
    report = tmp_path / "report"
    t0 = time.monotonic()
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.cli",
            "mission",
            "Go to the farthest pillar.",
            "--local-url",
            dead,
            "--report",
            str(report),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == EXIT_CONFIG, r.stdout + r.stderr
    assert f"executor model endpoint {dead} is unreachable" in r.stderr and "--local-url" in r.stderr
    assert "starting the stack" not in r.stdout and not report.exists()  # nothing started, nothing written
    assert time.monotonic() - t0 < 60  # not the mission's time limit


def test_the_probe_accepts_a_server_that_wants_a_key_and_names_a_model_it_lacks() -> None:
    from services.heuristic_vlm.app import App
    from services.heuristic_vlm.service import HttpServer
    from services.mission.runner import probe_models

    server = HttpServer(App(), "127.0.0.1", 0)
    try:
        assert probe_models(server.base_url, "uvla-heuristic") == ("", "")
        error, note = probe_models(server.base_url, "Qwen/Qwen2.5-VL-7B-Instruct")
        assert error == "" and "does not list model 'Qwen/Qwen2.5-VL-7B-Instruct'" in note
        error, _ = probe_models(server.base_url.replace("/v1", "/nope/v1"), "")
        assert error == ""  # a 404 is an answer: the endpoint is there
    finally:
        server.close()
