"""Versioned prompt templates: shared/prompts/<name>.v<N>.txt, `$var` placeholders (string.Template).

`load_template("executor_system")` takes the highest version; `load_template("executor_system.v1")`
pins one. The template id (name.vN) goes with every decision and plan so a log names its prompt.
"""

from __future__ import annotations

import dataclasses
import functools
import re
import string
from pathlib import Path

PROMPTS_DIR = Path(__file__).resolve().parents[1] / "prompts"
_NAME = re.compile(r"^([a-z][a-z0-9_]*)(?:\.v(\d+))?$")


@dataclasses.dataclass(frozen=True)
class Template:
    name: str
    version: int
    text: str

    @property
    def id(self) -> str:
        return f"{self.name}.v{self.version}"

    @property
    def variables(self) -> frozenset[str]:
        found = set()
        for m in string.Template.pattern.finditer(self.text):
            var = m.group("named") or m.group("braced")
            if var:
                found.add(var)
        return frozenset(found)

    def render(self, **values: object) -> str:
        missing = self.variables - set(values)
        if missing:
            raise ValueError(f"template {self.id}: missing values for {', '.join(sorted(missing))}")
        return string.Template(self.text).substitute({k: str(v) for k, v in values.items()})


@functools.cache
def load_template(name: str, directory: Path = PROMPTS_DIR) -> Template:
    m = _NAME.match(name)
    if not m:
        raise ValueError(f"bad template name {name!r} (expected e.g. executor_system or executor_system.v1)")
    base, pinned = m.group(1), m.group(2)
    if pinned is not None:
        path = directory / f"{base}.v{pinned}.txt"
        if not path.is_file():
            raise ValueError(f"no prompt template {path.name} in {directory}")
        return Template(base, int(pinned), path.read_text())
    versions = []
    for p in directory.glob(f"{base}.v*.txt"):
        vm = re.match(rf"^{re.escape(base)}\.v(\d+)\.txt$", p.name)
        if vm:
            versions.append((int(vm.group(1)), p))
    if not versions:
        raise ValueError(f"no prompt template {base}.v<N>.txt in {directory}")
    version, path = max(versions)
    return Template(base, version, path.read_text())


def render(name: str, **values: object) -> str:
    return load_template(name).render(**values)
