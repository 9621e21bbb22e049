"""Render camera views of a scenario to PNG: one view, or a contact sheet over turbidities.

    python -m tools.render_view --scenario case_study --out view.png
    python -m tools.render_view --scenario case_study --sheet 0.5,2,5,10,18 --out sheet.png
    python -m tools.render_view --pose 1.0,0.0,1.5 --euler 0,0,0.3 --ntu 5 --out v.png

The pose defaults to the scenario's start; NTU defaults to the scenario's water.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from services.camera.render import Renderer, RenderParams
from shared.scenario import ScenarioError, load_scenario


def _floats(text: str, n: int | None = None) -> list[float]:
    vals = [float(v) for v in text.split(",") if v.strip()]
    if n is not None and len(vals) != n:
        raise argparse.ArgumentTypeError(f"expected {n} comma-separated numbers, got {text!r}")
    return vals


def contact_sheet(images: Sequence[np.ndarray], labels: Sequence[str], columns: int = 3) -> np.ndarray:
    """Tiles with a label each, `columns` per row, black padding."""
    h, w = images[0].shape[:2]
    tiles = []
    for img, label in zip(images, labels, strict=True):
        tile = img.copy()
        cv2.rectangle(tile, (0, 0), (w, 34), (0, 0, 0), -1)
        cv2.putText(tile, label, (10, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2, cv2.LINE_AA)
        tiles.append(tile)
    while len(tiles) % columns:
        tiles.append(np.zeros_like(images[0]))
    rows = [np.hstack(tiles[i : i + columns]) for i in range(0, len(tiles), columns)]
    return np.vstack(rows)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="render_view", description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    ap.add_argument("--scenario", default="case_study", help="built-in name or TOML path")
    ap.add_argument("--pose", help="x,y,depth in m (default: the scenario's start)")
    ap.add_argument("--euler", help="roll,pitch,yaw in rad (default: 0,0,start yaw)")
    ap.add_argument("--ntu", type=float, default=-1.0, help="turbidity override (-1: scenario's)")
    ap.add_argument("--sheet", help="comma-separated NTU values: write a contact sheet instead")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--fov", type=float, default=80.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="view.png")
    args = ap.parse_args(argv)
    try:
        sc = load_scenario(args.scenario)
        pose = _floats(args.pose, 3) if args.pose else list(sc.start.position_m)
        euler = _floats(args.euler, 3) if args.euler else [0.0, 0.0, sc.start.yaw_rad]
        ntus = _floats(args.sheet) if args.sheet else [args.ntu]
        images, labels = [], []
        for ntu in ntus:
            p = RenderParams(
                width=args.width, height=args.height, fov_deg=args.fov, turbidity_ntu=ntu, seed=args.seed
            )
            images.append(Renderer(sc, p).render(pose, euler, 0))
            labels.append(f"{sc.name}  {sc.water.turbidity_ntu if ntu < 0 else ntu:g} NTU")
    except (ScenarioError, ValueError, argparse.ArgumentTypeError) as e:
        print(f"render_view: {e}", file=sys.stderr)
        return 2
    out = contact_sheet(images, labels) if args.sheet else images[0]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(args.out, out):
        print(f"render_view: cannot write {args.out}", file=sys.stderr)
        return 1
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
