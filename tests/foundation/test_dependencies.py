"""Every third-party module that shared/ and services/ import is a run-time dependency in pyproject.toml
(a dev-only one would be missing from the Docker image, which installs only `dependencies`)."""

from __future__ import annotations

import ast
import importlib.metadata
import re
import sys
import tomllib

from tests.support import REPO


def _imported_top_levels() -> dict[str, str]:
    """Top-level module -> a file that imports it, over shared/ and services/."""
    out: dict[str, str] = {}
    for path in sorted([*REPO.glob("shared/**/*.py"), *REPO.glob("services/**/*.py")]):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                out.setdefault(name.split(".")[0], str(path.relative_to(REPO)))
    return out


def _normalise(dist: str) -> str:
    return re.sub(r"[-_.]+", "-", dist).lower()


def test_runtime_imports_are_runtime_dependencies() -> None:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    declared = {_normalise(re.split(r"[<>=!~\[; ]", d, maxsplit=1)[0]) for d in project["dependencies"]}
    dists = importlib.metadata.packages_distributions()
    missing = []
    for module, where in _imported_top_levels().items():
        if module in sys.stdlib_module_names or module in ("shared", "services", "__future__"):
            continue
        provided = {_normalise(d) for d in dists.get(module, [])}
        assert provided, f"{module} (imported by {where}) is installed by no distribution"
        if not provided & declared:
            missing.append(f"{module} ({where}) from {sorted(provided)}")
    assert not missing, "imported at run time but not in [project].dependencies: " + ", ".join(missing)
