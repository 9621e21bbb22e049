"""The MPC's solver as C: CasADi's code generation of the whole sqpmethod + qrqp solver, compiled by gcc.

The generated code runs the same algorithm as the plugin (the qrqp runtime is the same C), so a
solve gives the same numbers (tests/mpc/test_codegen.py compares them) at about three quarters of
the time: the NLP's functions run compiled instead of in CasADi's virtual machine, and the
plugin's bookkeeping goes. What it does not give is the plugin's `stats()`: a solve counts as
failed when its result is not finite.

The shared object is cached under UVLA_CACHE_DIR (default ~/.cache/uvla)/casadi, keyed by a hash of
the problem (every parameter that shapes it), the CasADi version and the model's source; never
in the repository. `make setup` builds the default problem (`python -m services.mpc.codegen`); a
problem that is not built yet runs on the plugin while gcc builds it in the background for the
next start. `UVLA_MPC_CODEGEN=0` (or no C compiler) keeps the plugin. Each start logs which runs.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca

log = logging.getLogger("uvla.mpc")
HERE = Path(__file__).resolve().parent
BUILD_STALE_S = 600.0  # a build lock older than this is taken as abandoned
CFLAGS = ("-O2", "-fPIC", "-shared")  # -O2: 6 % faster solves than -O1 for 15 s of build instead of 7


def cache_dir() -> Path:
    return Path(os.environ.get("UVLA_CACHE_DIR") or Path.home() / ".cache" / "uvla") / "casadi"


def problem_key(*parts: object) -> str:
    """A hash of what defines the generated code: the problem's parameters, CasADi, this package's source."""
    h = hashlib.sha256()
    h.update(repr(parts).encode())
    h.update(str(ca.__version__).encode())  # type: ignore[attr-defined]  # set at run time, not in the stubs
    h.update(" ".join(CFLAGS).encode())
    for path in (HERE / "model.py", HERE / "codegen.py", HERE.parents[1] / "shared" / "vehicle.py"):
        h.update(path.read_bytes())
    return h.hexdigest()[:20]


def _library(key: str) -> Path:
    return cache_dir() / f"mpc_{key}.so"


def build(solver: ca.Function, key: str) -> Path:
    """Generate and compile now (blocking); returns the cached library."""
    out = _library(key)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="uvla-mpc-") as tmp:
        src = _generate(solver, Path(tmp))
        _compile(src, out)
    return out


def _generate(solver: ca.Function, where: Path) -> Path:
    cwd = os.getcwd()
    os.chdir(where)  # CodeGenerator writes into the working directory
    try:
        gen = ca.CodeGenerator("mpc_solver.c", {"with_header": False})
        gen.add(solver)
        gen.generate()
    finally:
        os.chdir(cwd)
    return where / "mpc_solver.c"


def _compile(src: Path, out: Path) -> None:
    cc = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
    if cc is None:
        raise FileNotFoundError("no C compiler (gcc or cc) on PATH")
    tmp_out = out.with_suffix(f".{os.getpid()}.tmp")
    subprocess.run(
        [cc, *CFLAGS, str(src), "-o", str(tmp_out), "-lm"], check=True, capture_output=True, timeout=900
    )
    os.replace(tmp_out, out)  # atomic: a process loading it never sees half a file


def _build_in_background(solver: ca.Function, key: str) -> None:
    """Generate here (CasADi is not thread-safe), compile in a detached gcc, once per key and machine."""
    out = _library(key)
    lock = out.with_suffix(".building")
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        if lock.exists() and time.time() - lock.stat().st_mtime < BUILD_STALE_S:
            return  # another process is building it
        lock.write_text(str(os.getpid()))
        where = Path(tempfile.mkdtemp(prefix="uvla-mpc-"))
        src = _generate(solver, where)
        cc = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
        if cc is None:
            lock.unlink(missing_ok=True)
            return
        tmp_out = out.with_suffix(f".{os.getpid()}.tmp")
        script = (
            f'nice "{cc}" {" ".join(CFLAGS)} "{src}" -o "{tmp_out}" -lm && mv "{tmp_out}" "{out}"; '
            f'rm -rf "{where}" "{lock}"'
        )
        # Detached (the shell returns at once; the build outlives this process if it must).
        subprocess.run(
            ["sh", "-c", f"({script}) >/dev/null 2>&1 &"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            timeout=30,
            check=False,
        )
    except (OSError, subprocess.SubprocessError) as e:
        log.warning("MPC solver: background build not started", extra={"error": str(e)[:200]})


def compiled_solver(solver: ca.Function, key: str, build_missing: bool = True) -> ca.Function | None:
    """The generated solver from the cache, or None (the plugin runs; a build may be started)."""
    if os.environ.get("UVLA_MPC_CODEGEN", "1") == "0":
        log.info("MPC solver: CasADi plugin", extra={"why": "UVLA_MPC_CODEGEN=0"})
        return None
    lib = _library(key)
    if lib.exists():
        try:
            fn = ca.external(solver.name(), str(lib))
        except RuntimeError as e:
            log.warning(
                "MPC solver: CasADi plugin", extra={"why": f"cached library does not load: {e}"[:300]}
            )
            return None
        log.info("MPC solver: generated C", extra={"library": str(lib)})
        return fn
    log.info(
        "MPC solver: CasADi plugin",
        extra={
            "why": "generated C not built yet" + ("; building it in the background" if build_missing else "")
        },
    )
    if build_missing:
        _build_in_background(solver, key)
    return None


def main() -> int:  # python -m services.mpc.codegen: build the default problem's solver now (make setup)
    import sys  # noqa: PLC0415

    logging.basicConfig(stream=sys.stdout, level=logging.INFO, format="%(message)s")
    from services.mpc.controller import ControllerSettings, MotionController  # noqa: PLC0415
    from shared.vehicle import load_vehicle  # noqa: PLC0415

    os.environ["UVLA_MPC_CODEGEN"] = "0"  # the plugin, to generate from
    ctrl = MotionController(load_vehicle(), ControllerSettings())
    assert ctrl.mpc is not None
    t0 = time.perf_counter()
    path = build(ctrl.mpc._solver, ctrl.mpc.codegen_key)
    print(f"MPC solver: generated C built in {time.perf_counter() - t0:.1f} s: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
