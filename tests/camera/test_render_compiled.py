"""The renderer's compiled environment and optics (services/camera/_kernels.py) against its numpy path.

Tolerance, stated: none. Frames are pixel-identical (and the linear radiance and range bit-identical),
because the kernels do numpy's float32 arithmetic in numpy's order and take numpy's exponentials.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from services.camera.render import Renderer, RenderParams
from shared.scenario import load_scenario

POSES = [
    ((0.0, 0.0, 1.5), (0.0, 0.0, 0.0)),
    ((0.6, 0.3, 1.2), (0.05, 0.1, 0.8)),
    ((1.2, -0.4, 0.3), (0.0, -0.35, -1.2)),
    ((0.3, 0.2, 1.9), (0.0, 0.4, 2.6)),
    ((-0.5, 1.0, 0.0), (0.0, 0.0, 3.0)),
]
CASES = [
    ("case_study", {}),
    ("case_study", {"turbidity_ntu": 18.0}),
    ("board_letter", {"noise": False}),
    ("open_water_target", {"lamp_power": 0.0}),
    ("tunnel", {"forward_scatter": False}),
    ("pillars_current", {"width": 640, "height": 480}),
]


@pytest.mark.parametrize(("scenario", "kw"), CASES, ids=[f"{s}-{'-'.join(k) or 'default'}" for s, k in CASES])
def test_compiled_frames_are_pixel_identical(scenario: str, kw: dict[str, object]) -> None:
    sc = load_scenario(scenario)
    params = dataclasses.replace(RenderParams(width=320, height=240), **kw)  # type: ignore[arg-type]
    fast, ref = Renderer(sc, params), Renderer(sc, params, compiled=False)
    assert fast.compiled and not ref.compiled
    for i, (pos, euler) in enumerate(POSES):
        rates = (0.0, 0.3 * i, -0.5 * i)
        a, ra = fast.render_with_range(pos, euler, i, angular_velocity_body_radps=rates)
        b, rb = ref.render_with_range(pos, euler, i, angular_velocity_body_radps=rates)
        assert np.array_equal(a, b), f"pose {i}: {int((a != b).sum())} values differ"
        assert np.array_equal(ra, rb)
        la, _ = fast.render_linear(pos, euler, i)
        lb, _ = ref.render_linear(pos, euler, i)
        assert np.array_equal(la, lb)
    assert a.std() > 1.0  # a real image, not a blank one


def test_low_light_is_identical_too() -> None:
    sc = load_scenario("case_study")
    sc = dataclasses.replace(sc, water=dataclasses.replace(sc.water, surface_irradiance=0.05))
    p = RenderParams(width=320, height=240)
    a = Renderer(sc, p).render((0.0, 0.0, 1.5), (0.0, 0.0, 0.2), 7)
    b = Renderer(sc, p, compiled=False).render((0.0, 0.0, 1.5), (0.0, 0.0, 0.2), 7)
    assert np.array_equal(a, b)
