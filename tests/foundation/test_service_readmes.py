"""Every service has a README in one shape, and its generated blocks agree with the code.

The generator (tools/service_readme.py) runs as a real process: on the tree (`--check` must pass),
and on a copy of the tree whose code is changed, to show that `--check` fails when a default or a
subscription changes, when a README or a section is missing, and that `--write` mends the blocks
without touching the prose.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from shared import keys
from tools import service_readme as sr

REPO = Path(__file__).resolve().parents[2]
# The services of the brief; any other console script `services.<name>.__main__:main` joins them.
KNOWN = {
    "sim",
    "camera",
    "enhance",
    "mpc",
    "cerebellum",
    "brain_gateway",
    "heuristic_vlm",
    "link_emu",
    "recorder",
    "router",
    "diag",
    "mavlink_bridge",
    "ardusub_emu",
    "foxglove_live",
    "ros2_bridge",
}


def run_tool(cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(cwd), "PYTHONDONTWRITEBYTECODE": "1"}
    return subprocess.run(
        [sys.executable, "-m", "tools.service_readme", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )


def test_the_services_are_the_console_scripts() -> None:
    names = set(sr.service_names())
    assert KNOWN <= names
    assert "uvla" not in names and "launcher" not in names and "mission" not in names


@pytest.mark.parametrize("name", sr.service_names())
def test_each_readme_has_the_sections_and_blocks(name: str) -> None:
    path = sr.readme_path(name)
    assert path.is_file(), f"{path} is missing: python -m tools.service_readme --write"
    text = path.read_text()
    headings = sr.sections(text)
    missing = [s for s in sr.SECTIONS if s not in headings]
    assert not missing, f"{path}: no section {missing}"
    assert [h for h in headings if h in sr.SECTIONS] == list(sr.SECTIONS), f"{path}: sections out of order"
    assert text.startswith(f"# {name} — ")
    blocks = [m.group("name") for m in sr.BLOCK_RE.finditer(text)]
    assert sorted(blocks) == sorted(sr.BLOCKS), f"{path}: generated blocks {blocks}"
    for block, section in sr.BLOCKS.items():  # each block sits in its own section
        body = text.split(f"## {section}\n", 1)[1].split("\n## ", 1)[0]
        assert f"<!-- generated:{block} -->" in body, f"{path}: the {block} block is not under '## {section}'"
    assert sr.PLACEHOLDER not in text
    # Prose of its own in the hand-written sections, not only the generated text.
    for section in ("What it is", "Failure behaviour"):
        body = sr.BLOCK_RE.sub("", text.split(f"## {section}\n", 1)[1].split("\n## ", 1)[0])
        assert len(body.split()) >= 25, f"{path}: '## {section}' has almost no prose"
    assert sr.stale_keys(text) == []


def test_check_passes_on_the_tree() -> None:
    done = run_tool(REPO, "--check")
    assert done.returncode == 0, done.stderr
    assert f"{len(sr.service_names())} service READMEs agree with the code" in done.stdout


def _copy_tree(dst: Path) -> Path:
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for part in ("shared", "services", "tools"):
        shutil.copytree(REPO / part, dst / part, ignore=ignore)
    shutil.copy2(REPO / "pyproject.toml", dst / "pyproject.toml")
    (dst / "tests" / "deploy").mkdir(parents=True)
    for f in ("tests/__init__.py", "tests/deploy/__init__.py", "tests/deploy/metrics_scan.py"):
        shutil.copy2(REPO / f, dst / f)
    return dst


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert text.count(old) == 1, f"{path}: {old!r} not found once"
    path.write_text(text.replace(old, new))


def test_check_fails_on_changed_code_and_write_mends_only_the_blocks(tmp_path: Path) -> None:
    root = _copy_tree(tmp_path / "repo")
    diag = root / "services" / "diag"
    # A changed default, a new nested field with a unit and a comment, a new subscription.
    _edit(
        diag / "service.py",
        'responder: str = "diag"',
        'responder: str = "echo"\n'
        "    bus_extra: BusConfig = dataclasses.field(default_factory=BusConfig)\n"
        "    reply_delay_s: float = 0.25  # wait this long before answering",
    )
    _edit(
        diag / "service.py",
        "from shared.config import ServiceConfig",
        "from shared.config import BusConfig, ServiceConfig",
    )
    _edit(
        diag / "service.py",
        "        self.pongs = bus.publisher(keys.DIAG_PONG)",
        "        self.pongs = bus.publisher(keys.DIAG_PONG)\n"
        "        self.links = bus.subscribe(keys.LINK_STATE) if config.responder else None",
    )
    readme = diag / "README.md"
    before = readme.read_text()
    # Another README loses a section; a third is gone.
    _edit(root / "services" / "recorder" / "README.md", "## Failure behaviour\n", "## What goes wrong\n")
    (root / "services" / "router" / "README.md").unlink()

    done = run_tool(root, "--check", "diag", "recorder", "router")
    assert done.returncode == 1
    err = done.stderr
    assert "services/diag/README.md: the 'config' block differs from the code" in err
    assert "services/diag/README.md: the 'inputs' block differs from the code" in err
    assert "services/diag/README.md: the 'outputs' block" not in err  # unchanged: not reported
    assert "services/recorder/README.md: no '## Failure behaviour' section" in err
    assert "services/router/README.md: missing" in err
    assert re.search(r'\+\| `responder` \| str \| `"echo"`', err), err  # the diff shows the new default

    wrote = run_tool(root, "--write", "diag", "router")  # it then reports what is still off
    assert wrote.returncode == 0, wrote.stderr
    assert "services/diag/README.md" not in wrote.stderr  # diag agrees with its code now
    # A new README is a skeleton in the one shape, refused until its prose is written.
    assert "services/router/README.md: still has '(to be written)' prose" in wrote.stderr
    assert sr.sections((root / "services" / "router" / "README.md").read_text()) == list(sr.SECTIONS)
    after = readme.read_text()
    assert sr.BLOCK_RE.sub("", after) == sr.BLOCK_RE.sub("", before)  # the prose is as it was
    config = re.search(r"<!-- generated:config -->\n(.*?)<!-- /generated -->", after, re.S)
    assert config is not None
    assert '| `responder` | str | `"echo"` | — | — |' in config.group(1)
    assert "| `reply_delay_s` | float | `0.25` | s | wait this long before answering |" in config.group(1)
    assert '| `bus_extra.connect` | list of str | `["tcp/127.0.0.1:7447"]` |' in config.group(1)
    assert "| `uvla/{v}/link/state` (`LINK_STATE`) | `LinkState` | latest |" in after
    assert "`config.responder`" in after  # the condition of the new subscription


def test_keys_are_followed_through_names_loops_and_conditions(tmp_path: Path) -> None:
    pkg = tmp_path / "services" / "fake"
    pkg.mkdir(parents=True)
    (pkg / "service.py").write_text(
        "from shared import keys\n"
        "from shared.keys import MISSION as M\n"
        "INPUTS = (keys.NAV_STATE, keys.SIM_CLOCK)\n"
        "class Fake:\n"
        "    def __init__(self, bus, config):\n"
        "        self.topic = keys.CAMERA_RAW\n"
        "        self.inboxes = [bus.subscribe(t) for t in INPUTS]\n"
        "        frames = keys.CAMERA_ENHANCED if config.enhanced else self.topic\n"
        "        self.frames = bus.subscribe(frames)\n"
        "        self.raw = bus.subscribe_raw(bus.key_of(keys.VEHICLE_UPLINK_WILDCARD))\n"
        "        bus.on_message(M, print)\n"
        "        for r in keys.LINK_ROUTES:\n"
        "            bus.publisher(r.dst)\n"
        "        if config.hold:\n"
        "            bus.publish(keys.SIM_HOLD, None)\n"
        "        bus.publish(self.unknown, None)\n"
    )
    found = sr.scan_io("fake", tmp_path)
    inputs = {(r.key, r.delivery, r.when) for r in found.inputs}
    assert inputs == {
        ("uvla/{v}/nav/state", "latest", ""),
        ("uvla/{v}/sim/clock", "latest", ""),
        ("uvla/{v}/camera/enhanced", "latest", "`config.enhanced`"),
        ("uvla/{v}/camera/raw", "latest", "`not (config.enhanced)`"),
        ("uvla/{v}/uplink/**", "raw bytes", ""),
        ("uvla/{v}/mission", "every sample (callback)", ""),
    }
    outputs = {(r.key, r.when) for r in found.outputs}
    routes = {(r.dst.template, "") for r in keys.LINK_ROUTES}  # the loop is followed through every route
    assert ("uvla/shore/{v}/uplink/plan_request", "") in routes and ("uvla/{v}/downlink/plan", "") in routes
    assert outputs == {*routes, ("uvla/{v}/sim/hold", "`config.hold`")}
    assert len(found.unresolved) == 1 and "self.unknown" in found.unresolved[0]


@pytest.mark.parametrize(
    ("field", "comment", "unit"),
    [
        ("timeout_s", "", "s"),
        ("frame_wait_s", "wall: how long to wait", "s, wall clock"),
        ("snapshot_wait_wall_s", "", "s, wall clock"),
        ("motion_timeout_s", "clock time: a command not done by then", "s, service clock"),
        ("connect_timeout_ms", "", "ms"),
        ("range_m", "", "m"),
        ("rate_hz", "", "Hz"),
        ("turbidity_ntu", "", "NTU"),
        ("metric_width_px", "", "px"),
        ("drag_min_speed_mps", "", "m/s"),
        ("water_density_kgpm3", "", "kg/m³"),
        ("fps", "", "frames/s"),
        ("battery_full_v", "", "V"),
        ("rays_v", "", ""),
        ("temperature_c", "", "°C"),
        ("volume_db_per_ntu", "", "dB/NTU"),
        ("transmit_frequency_khz", "", "kHz"),
        ("queue_depth", "", ""),
        ("seed", "", ""),
    ],
)
def test_units_come_from_the_name_and_the_comment(field: str, comment: str, unit: str) -> None:
    assert sr.unit_of(field, comment) == unit


def test_a_key_named_in_the_prose_must_exist() -> None:
    assert sr.stale_keys("reads `nav/state` and `uvla/{v}/uplink/**`, writes `out/mpc/x.png`") == []
    assert sr.stale_keys("reads `nav/stat` and `uvla/{v}/nowhere/**`") == ["nav/stat", "uvla/{v}/nowhere/**"]
    text = "<!-- generated:inputs -->\n`nav/stat`\n<!-- /generated -->\n"
    assert sr.stale_keys(text) == []  # generated text is the code's, not checked as prose
