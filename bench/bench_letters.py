"""Letters as the embedded brain reads them off rendered boards (issue 14 item 4: a letter it commits to).

Boards of generated `letter` and `question` layouts (seeds 3000-3011: no detector was mended on
them) are rendered by the camera renderer at 0.5, 5 and 10 NTU, from 0.8-3.5 m in front of the board,
up to 20 deg off its axis, the camera turned up to 15 deg off it, and go the way the stack sends them: JPEG
(the camera's quality), the default enhancement, JPEG again (the enhancer's quality). The brain's
`detect_boards` then reads them; the detection nearest the middle of the view is the board's read.
Views that face away from every board (60 deg and more) measure what it reads where there is no letter.

Figures, per NTU: `letter_read_right_<ntu>ntu` (share of board views read as their letter),
`letter_read_wrong_<ntu>ntu` (read as another letter: the failure that ends a mission wrongly) and
`letter_phantom_<ntu>ntu` (share of empty views where any letter was read). Wilson 95 % intervals
are printed beside them.
"""

from __future__ import annotations

import dataclasses
import math
import random

import numpy as np

from bench.common import record
from services.camera.render import Renderer, RenderParams
from services.enhance.pipeline import DEFAULT_STAGES, PipelineParams, enhance
from services.heuristic_vlm.vision import detect_boards
from services.mission.benchmark import wilson
from services.mission.evaluation.generators import generate
from shared.frames import decode_image, encode_jpeg

SEEDS = range(3000, 3012)
NTUS = (0.5, 5.0, 10.0)
VIEWS_PER_BOARD = 3
EMPTY_VIEWS = 4  # per layout and NTU
CAMERA_JPEG, ENHANCED_JPEG = 85, 90  # services/camera and services/enhance defaults


def _as_seen(img: np.ndarray) -> np.ndarray:
    raw = decode_image(encode_jpeg(img, CAMERA_JPEG))
    return decode_image(encode_jpeg(enhance(raw, DEFAULT_STAGES, PipelineParams()), ENHANCED_JPEG))


@dataclasses.dataclass
class Tally:
    right: int = 0
    wrong: int = 0
    views: int = 0
    phantom: int = 0
    empty: int = 0


def measure(seeds: range = SEEDS, rng_seed: int = 0) -> dict[float, Tally]:
    rng = random.Random(rng_seed)
    out = {ntu: Tally() for ntu in NTUS}
    for family in ("letter", "question"):
        for seed in seeds:
            sc = generate(family, seed).scenario
            boards = [o for o in sc.objects if o.kind == "board"]
            for ntu in NTUS:
                t = out[ntu]
                r = Renderer(sc, RenderParams(width=640, height=480, max_render_width=320, turbidity_ntu=ntu))
                for b in boards:
                    for _ in range(VIEWS_PER_BOARD):
                        dist = rng.uniform(0.8, 3.5)
                        a = b.facing_rad + math.radians(rng.uniform(-20.0, 20.0))
                        x = b.position_m[0] + (dist + 0.2) * math.cos(a)  # the camera is 0.2 m ahead
                        y = b.position_m[1] + (dist + 0.2) * math.sin(a)
                        yaw = math.atan2(b.position_m[1] - y, b.position_m[0] - x) + math.radians(
                            rng.uniform(-15.0, 15.0)
                        )
                        img = r.render(
                            (x, y, b.z_m + rng.uniform(-0.1, 0.1)), (0.0, 0.0, yaw), rng.randrange(1000)
                        )
                        near = min(
                            detect_boards(_as_seen(img)), key=lambda d: abs(d.bearing_rad), default=None
                        )
                        read = near.letter if near is not None else ""
                        t.views += 1
                        t.right += read == b.letter
                        t.wrong += bool(read) and read != b.letter
                tank = sc.tank
                for _ in range(EMPTY_VIEWS):
                    x = rng.uniform(tank.x_min_m + 0.5, tank.x_max_m - 0.5)
                    y = rng.uniform(tank.y_min_m + 0.5, tank.y_max_m - 0.5)
                    for _ in range(50):
                        yaw = rng.uniform(-math.pi, math.pi)
                        if all(
                            abs(
                                (math.atan2(b.position_m[1] - y, b.position_m[0] - x) - yaw + math.pi)
                                % math.tau
                                - math.pi
                            )
                            > math.radians(60.0)
                            for b in boards
                        ):
                            break
                    else:
                        continue
                    img = r.render((x, y, rng.uniform(0.5, 2.0)), (0.0, 0.0, yaw), rng.randrange(1000))
                    t.empty += 1
                    t.phantom += any(d.letter for d in detect_boards(_as_seen(img)))
    return out


def main() -> None:
    figs: dict[str, tuple[float, str]] = {}
    for ntu, t in measure().items():
        label = f"{ntu:g}ntu"
        for name, k, n in (
            ("right", t.right, t.views),
            ("wrong", t.wrong, t.views),
            ("phantom", t.phantom, t.empty),
        ):
            key = f"letter_read_{name}_{label}" if name != "phantom" else f"letter_phantom_{label}"
            lo, hi = wilson(k, n)
            figs[key] = (k / n if n else 0.0, f"share of {n} views")
            print(f"{key:28s} {k:3d}/{n:3d}  {k / max(n, 1):.3f}  [{lo:.3f}, {hi:.3f}]")
    record(figs)


if __name__ == "__main__":
    main()
