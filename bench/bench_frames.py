"""Frame codec benchmark: what a decompression bomb costs each decoder (issue 21), and the guard's cost.

    .venv/bin/python -m bench.run frames
    .venv/bin/python -m bench.bench_frames --unguarded   # also what plain cv2.imdecode pays (1.5 GB)

The bombs (bench/bombs.py) are issue 21's: a 0.75 MB PNG that is really 16000 x 16000 and a 0.75 MB
JPEG that is really 8000 x 8000, both sent as frames declared 640 x 480 (and, to the model server,
as data URLs). Each decoder runs in its own child process: first a good 640 x 480 frame (so the
normal decode buffers are already counted), then the bomb `REPEATS` times. `*_reject_ms` is the
median wall time of one bomb, `*_extra_mb` the growth of the child's peak RSS over its baseline.
Targets: under 50 ms and 50 MB. Decoders: the enhance service's frame handling (counts the
rejection), the cerebellum's `frame_to_jpeg`, the model server's image decode (`model_server`: the
data URL's base64 and header) and its whole chat request (`model_server_request`: in-process WSGI, the
1 MB JSON body's parsing included, which any 1 MB request costs).
"""

from __future__ import annotations

import argparse
import base64
import functools
import io
import json
import resource
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from bench.bombs import good_jpeg, jpeg_bomb, png_bomb
from bench.common import median, record

REPEATS = 20
DECODERS = ("enhance", "cerebellum", "model_server", "model_server_request")
BOMBS: dict[str, Callable[[], bytes]] = {"png": png_bomb, "jpeg": jpeg_bomb}
REPO = Path(__file__).resolve().parents[1]


def _peak_mb() -> float:
    """Peak RSS of this process, MB (VmHWM; ru_maxrss where /proc is not there)."""
    status = Path("/proc/self/status")
    if status.exists():
        for line in status.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _reset_peak() -> None:
    """Start the peak from the current RSS (Linux >= 4.0), so set-up before the measurement does not hide it."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass


@functools.cache
def _url(data: bytes, enc: str) -> str:
    """The data URL a client sends (built once: its cost is the client's, not the decoder's)."""
    return f"data:image/{enc};base64,{base64.b64encode(data).decode()}"


def _decoder(name: str) -> Callable[[bytes, str], bool]:
    """A callable that feeds one image (bytes, encoding) to the named decoder; True if it was used."""
    from shared.messages import CameraFrame

    def frame(data: bytes, encoding: str) -> CameraFrame:
        return CameraFrame(seq=1, width=640, height=480, encoding=encoding, data=data)  # type: ignore[arg-type]

    if name == "enhance":
        from services.enhance.service import EnhanceConfig, EnhanceService
        from shared.bus import MemoryBus
        from shared.clock import SimClock

        svc = EnhanceService(EnhanceConfig(), MemoryBus(), SimClock())
        return lambda data, enc: svc.handle(frame(data, enc)) is not None
    if name == "cerebellum":
        from services.cerebellum import logic

        def cerebellum(data: bytes, enc: str) -> bool:
            try:
                logic.frame_to_jpeg(frame(data, enc))
            except logic.FrameError:
                return False
            return True

        return cerebellum
    if name == "model_server":
        from services.heuristic_vlm.app import ApiError, _decode_data_url

        def image_part(data: bytes, enc: str) -> bool:
            try:
                _decode_data_url(_url(data, enc), "bench")
            except ApiError:
                return False
            return True

        return image_part
    if name == "model_server_request":
        from services.heuristic_vlm.app import App
        from shared.vlm.prompts import render

        app = App()
        system = render("executor_system")

        @functools.cache
        def request_body(data: bytes, enc: str) -> bytes:
            image = {"type": "image_url", "image_url": {"url": _url(data, enc)}}
            user = {"role": "user", "content": [{"type": "text", "text": "Mission: go"}, image]}
            return json.dumps(
                {"model": "uvla-heuristic", "messages": [{"role": "system", "content": system}, user]}
            ).encode()

        def chat_request(data: bytes, enc: str) -> bool:
            body = request_body(data, enc)
            status: list[str] = []
            environ = {
                "REQUEST_METHOD": "POST",
                "PATH_INFO": "/v1/chat/completions",
                "CONTENT_LENGTH": str(len(body)),
                "wsgi.input": io.BytesIO(body),
            }
            b"".join(app(environ, lambda s, h, *a: status.append(s)))
            return status[0].startswith("200")

        return chat_request
    if name == "unguarded":
        import cv2
        import numpy as np

        return lambda data, enc: cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) is not None
    raise ValueError(name)


def child(decoder: str, bomb: str) -> dict[str, float]:
    """Run in a fresh process: the figures of one decoder against one bomb."""
    feed = _decoder(decoder)
    good = good_jpeg()
    data = BOMBS[bomb]()
    for _ in range(3):
        assert feed(good, "jpeg"), "a good frame must pass"
    _reset_peak()
    base_mb = _peak_mb()
    times, used = [], 0
    for _ in range(REPEATS if decoder != "unguarded" else 1):
        t0 = time.perf_counter()
        used += feed(data, bomb)
        times.append((time.perf_counter() - t0) * 1e3)
    extra_mb = _peak_mb() - base_mb
    assert feed(good, "jpeg"), "the decoder must still take good frames"
    return {"reject_ms": median(times), "extra_mb": extra_mb, "used": float(used)}


def _in_child(decoder: str, bomb: str) -> dict[str, float]:
    r = subprocess.run(
        [sys.executable, "-m", "bench.bench_frames", "--child", decoder, bomb],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
    )
    if r.returncode != 0:
        raise RuntimeError(f"child {decoder}/{bomb} failed:\n{r.stderr[-2000:]}")
    return dict(json.loads(r.stdout.strip().splitlines()[-1]))


def guard_cost() -> dict[str, tuple[float, str]]:
    """The header check's cost on a good frame, and a good frame's decode with and without it."""
    import cv2
    import numpy as np

    from shared import frames
    from shared.messages import CameraFrame

    data = good_jpeg()
    f = CameraFrame(seq=1, width=640, height=480, encoding="jpeg", data=data)
    buf = np.frombuffer(data, np.uint8)

    def timed_us(fn: Callable[[], object], n: int) -> float:
        fn()
        out = []
        for _ in range(n):
            t0 = time.perf_counter()
            fn()
            out.append((time.perf_counter() - t0) * 1e6)
        return median(out)

    return {
        "frames_header_check_us_640x480": (timed_us(lambda: frames.check_frame(f), 2000), "us"),
        "frames_decode_ms_640x480": (timed_us(lambda: frames.decode_frame(f), 200) / 1e3, "ms"),
        "frames_cv2_decode_ms_640x480": (
            timed_us(lambda: cv2.imdecode(buf, cv2.IMREAD_COLOR), 200) / 1e3,
            "ms",
        ),
    }


def main(unguarded: bool = False) -> None:
    figures: dict[str, tuple[float, str]] = {}
    for bomb in BOMBS:
        for decoder in (*DECODERS, *(("unguarded",) if unguarded else ())):
            r = _in_child(decoder, bomb)
            if decoder != "unguarded" and r["used"]:
                raise AssertionError(f"{decoder} decoded the {bomb} bomb")
            figures[f"frames_{bomb}_bomb_{decoder}_ms"] = (r["reject_ms"], "ms")
            figures[f"frames_{bomb}_bomb_{decoder}_extra_mb"] = (r["extra_mb"], "MB")
    figures.update(guard_cost())
    if unguarded:  # context only, not a figure of the stack
        for name, value in figures.items():
            print(f"  {name:45s} {value[0]:14.4f} {value[1]}")
        return
    record(figures)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--unguarded", action="store_true", help="also decode the bombs with plain cv2.imdecode")
    p.add_argument("--child", nargs=2, metavar=("DECODER", "BOMB"), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        print(json.dumps(child(*args.child)))
    else:
        main(args.unguarded)
