"""docker/Dockerfile's runtime stage, played here on a model of the image's file system (no engine):
COPY keeps the mode the clone has (read from git's index, as a fresh checkout writes it) and root
ownership; RUN's mkdir/chown/chmod/useradd apply as they would. What the compose files run and
mount must then work for the image's user: the health check is executable and every named volume
of a service starts owned by that user (a fresh named volume copies the image directory's owner)."""

from __future__ import annotations

import dataclasses
import shlex
import subprocess
from pathlib import PurePosixPath

import pytest
import yaml

from tests.deploy.compose_support import COMPOSE_FILES
from tests.support import REPO

DOCKERFILE = REPO / "docker" / "Dockerfile"


@dataclasses.dataclass
class Node:
    is_dir: bool
    mode: int
    uid: int = 0
    gid: int = 0


@dataclasses.dataclass
class Image:
    files: dict[str, Node] = dataclasses.field(default_factory=dict)
    users: dict[str, int] = dataclasses.field(default_factory=lambda: {"root": 0})
    groups: dict[str, int] = dataclasses.field(default_factory=lambda: {"root": 0})
    user: tuple[int, int] = (0, 0)

    def mkdir(self, path: str, parents: bool) -> None:
        p = PurePosixPath(path)
        for d in [*reversed(p.parents), p] if parents else [p]:
            self.files.setdefault(str(d), Node(True, 0o755))

    def below(self, path: str) -> list[str]:
        return [k for k in self.files if k == path or k.startswith(path.rstrip("/") + "/")]


def git_modes() -> dict[str, int]:
    """path -> file mode as a fresh clone checks it out (git's index, not this worktree's disk)."""
    out = subprocess.run(
        ["git", "ls-files", "-s"], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout
    modes = {}
    for line in out.splitlines():
        meta, path = line.split("\t", 1)
        modes[path] = 0o755 if meta.split()[0] == "100755" else 0o644
    return modes


def runtime_stage() -> list[tuple[str, str]]:
    """(instruction, arguments) of the last stage, line continuations joined."""
    lines, cur = [], ""
    for raw in DOCKERFILE.read_text().splitlines():
        if raw.strip().startswith("#") and not cur:
            continue
        cur += raw.rstrip("\\").strip() + " " if raw.endswith("\\") else raw.strip()
        if not raw.endswith("\\"):
            if cur.strip():
                lines.append(cur.strip())
            cur = ""
    stages = [i for i, line in enumerate(lines) if line.upper().startswith("FROM ")]
    out = []
    for line in lines[stages[-1] + 1 :]:
        word, _, rest = line.partition(" ")
        out.append((word.upper(), rest))
    return out


def owner(img: Image, spec: str) -> tuple[int, int]:
    u, _, g = spec.partition(":")
    uid = int(u) if u.isdigit() else img.users[u]
    gid = (int(g) if g.isdigit() else img.groups[g]) if g else uid
    return uid, gid


def play(steps: list[tuple[str, str]], modes: dict[str, int] | None = None) -> Image:
    modes = git_modes() if modes is None else modes
    img = Image()
    for word, rest in steps:
        if word == "COPY":
            args = shlex.split(rest)
            if any(a.startswith("--from") for a in args):
                continue  # the built wheels, removed again after pip install
            chown = next((a.split("=", 1)[1] for a in args if a.startswith("--chown=")), "")
            chmod = next((int(a.split("=", 1)[1], 8) for a in args if a.startswith("--chmod=")), None)
            srcs, dst = [a for a in args[:-1] if not a.startswith("--")], args[-1]
            for src in srcs:
                tracked = {p: m for p, m in modes.items() if p == src or p.startswith(src.rstrip("/") + "/")}
                assert tracked, f"COPY {src}: nothing tracked by git there"
                for path, mode in tracked.items():
                    rel = path[len(src) :].lstrip("/")
                    target = str(PurePosixPath(dst) / rel) if rel else dst
                    img.mkdir(str(PurePosixPath(target).parent), parents=True)
                    uid, gid = owner(img, chown) if chown else (0, 0)
                    img.files[target] = Node(False, chmod if chmod is not None else mode, uid, gid)
        elif word == "RUN":
            for cmd in rest.split("&&"):
                argv = shlex.split(cmd)
                if not argv:
                    continue
                name, opts, paths = (
                    argv[0],
                    [a for a in argv[1:] if a.startswith("-")],
                    [a for a in argv[1:] if not a.startswith("-")],
                )
                if name == "groupadd":
                    img.groups[argv[-1]] = int(argv[argv.index("--gid") + 1])
                elif name == "useradd":
                    uid = int(argv[argv.index("--uid") + 1])
                    img.users[argv[-1]] = uid
                    if "--create-home" in argv:
                        home = argv[argv.index("--home-dir") + 1]
                        img.mkdir(home, parents=True)
                        img.files[home] = Node(True, 0o755, uid, int(argv[argv.index("--gid") + 1]))
                elif name == "mkdir":
                    for p in paths:
                        img.mkdir(p, parents="-p" in opts)
                elif name == "chown":
                    uid, gid = owner(img, paths[0])
                    for p in paths[1:]:
                        assert p in img.files, f"chown {p}: no such path in the image"
                        for k in img.below(p) if "-R" in opts else [p]:
                            img.files[k].uid, img.files[k].gid = uid, gid
                elif name == "chmod":
                    mode = int(paths[0], 8)
                    for p in paths[1:]:
                        assert p in img.files, f"chmod {p}: no such path in the image"
                        for k in img.below(p) if "-R" in opts else [p]:
                            img.files[k].mode = mode
        elif word == "USER":
            img.user = owner(img, rest.strip())
    return img


def can(img: Image, node: Node, bit: int) -> bool:
    """bit: 4 read, 2 write, 1 execute; for the image's runtime user."""
    uid, gid = img.user
    if uid == 0:
        return bit != 1 or bool(node.mode & 0o111)
    shift = 6 if node.uid == uid else 3 if node.gid == gid else 0
    return bool((node.mode >> shift) & bit)


@pytest.fixture(scope="module")
def image() -> Image:
    return play(runtime_stage())


def test_the_image_runs_as_the_service_user(image: Image) -> None:
    assert image.user == (10001, 10001) and image.users.get("uvla") == 10001


def test_the_health_check_every_compose_file_runs_is_executable_in_the_image(image: Image) -> None:
    commands = set()
    for path in COMPOSE_FILES.values():
        for svc in yaml.safe_load(path.read_text())["services"].values():
            test = (svc.get("healthcheck") or {}).get("test") or []
            if len(test) > 1 and test[0] == "CMD" and test[1].startswith("uvla-"):
                commands.add(test[1])
    assert commands == {"uvla-healthcheck"}
    node = image.files.get("/usr/local/bin/uvla-healthcheck")
    assert node is not None and not node.is_dir, "the image has no /usr/local/bin/uvla-healthcheck"
    assert can(image, node, 1) and can(image, node, 4), (
        f"uvla-healthcheck has mode {node.mode:o} for uid 10001"
    )
    assert (REPO / "docker" / "healthcheck.py").read_text().startswith("#!/usr/bin/env python3")
    assert git_modes()["docker/healthcheck.py"] == 0o755  # also runnable from a clone, outside the image


def test_every_named_volume_of_a_service_starts_writable_by_the_service_user(image: Image) -> None:
    checked = 0
    for path in COMPOSE_FILES.values():
        doc = yaml.safe_load(path.read_text())
        named = set(doc.get("volumes") or {})
        for name, svc in doc["services"].items():
            if not str(svc.get("image", "")).startswith("${UVLA_IMAGE"):
                continue  # only our image; prometheus, grafana, the router bring their own
            for vol in svc.get("volumes") or []:
                src, _, rest = (
                    vol.partition(":") if isinstance(vol, str) else (vol["source"], "", vol["target"])
                )
                target = rest.split(":")[0]
                if src not in named:
                    continue
                node = image.files.get(target)
                assert node is not None and node.is_dir, (
                    f"{path.parent.name}/{name}: {target} is not made in the image"
                )
                assert can(image, node, 2), (
                    f"{name}: {target} is owned {node.uid}:{node.gid} mode {node.mode:o}"
                )
                checked += 1
    assert checked >= 2  # the recorder's recordings in the full and the vehicle stacks


def test_the_model_of_the_steps_catches_what_it_should() -> None:
    """As on main before the fix: the health check committed 644 and copied as is, and no
    recordings directory in the image."""
    steps = [s for s in runtime_stage() if not (s[0] == "RUN" and s[1].startswith("chmod"))]
    steps = [(w, r.replace("/var/lib/uvla/recordings", "/var/lib/uvla")) for w, r in steps]
    img = play(steps, {**git_modes(), "docker/healthcheck.py": 0o644})
    assert not can(img, img.files["/usr/local/bin/uvla-healthcheck"], 1)
    assert "/var/lib/uvla/recordings" not in img.files and can(img, img.files["/var/lib/uvla"], 2)
