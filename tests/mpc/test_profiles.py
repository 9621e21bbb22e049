"""The paper's reference profile: exact values, the 1 s cycle, directions and levels."""

from __future__ import annotations

import pytest

from shared.motion import (
    CYCLE_S,
    SHAPE_AREA_S,
    make_profile,
    phase_at,
    shape,
    shape_integral,
)


@pytest.mark.parametrize(
    ("t", "expected"),
    [(0.0, 0.0), (0.1, 0.5), (0.2, 1.0), (0.35, 1.0), (0.5, 1.0), (0.75, 0.5), (1.0, 0.0), (1.5, 0.0)],
)
def test_shape_values(t: float, expected: float) -> None:
    assert shape(t) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize(("level", "v"), [("low", 0.2), ("medium", 0.5), ("high", 0.8)])
def test_translation_values(level: str, v: float) -> None:
    fwd = make_profile("forward", level)  # type: ignore[arg-type]
    back = make_profile("backward", level)  # type: ignore[arg-type]
    for t, s in [(0.1, 0.5), (0.2, 1.0), (0.5, 1.0), (0.75, 0.5), (1.0, 0.0)]:
        assert fwd.rate(t) == pytest.approx(v * s)
        assert back.rate(t) == pytest.approx(-v * s)
    assert fwd.total_travel == pytest.approx(0.65 * v)


@pytest.mark.parametrize(("level", "r"), [("low", 0.5), ("medium", 1.0), ("high", 1.5)])
def test_rotation_values_and_sign(level: str, r: float) -> None:
    right = make_profile("right", level)  # type: ignore[arg-type]
    left = make_profile("left", level)  # type: ignore[arg-type]
    assert right.axis == left.axis == "yaw"
    assert right.rate(0.3) == pytest.approx(r)  # r > 0 turns right (NED, z down)
    assert left.rate(0.3) == pytest.approx(-r)
    # theta_ref is the integral of r_ref
    assert right.travel(0.1) == pytest.approx(r * 0.025)
    assert right.travel(0.2) == pytest.approx(r * 0.1)
    assert right.travel(0.5) == pytest.approx(r * 0.4)
    assert right.travel(0.75) == pytest.approx(r * (0.4 + 0.25 - 0.0625))
    assert right.travel(1.0) == pytest.approx(r * 0.65)


def test_integral_matches_numerical_integration() -> None:
    n = 100000
    h = CYCLE_S / n
    total = sum(shape((i + 0.5) * h) for i in range(n)) * h
    assert total == pytest.approx(SHAPE_AREA_S, abs=1e-6)
    for t in (0.13, 0.37, 0.81):
        m = int(t / h)
        assert sum(shape((i + 0.5) * h) for i in range(m)) * h == pytest.approx(shape_integral(t), abs=1e-4)


def test_cycle_is_exactly_one_second_at_50hz() -> None:
    # at 20 ms steps exactly 50 steps carry a motion phase, the 51st (t = 1.0 s) is braking
    phases = [phase_at(k * 0.02) for k in range(60)]
    assert phases[:10] == ["accelerate"] * 10
    assert phases[10:25] == ["cruise"] * 15
    assert phases[25:50] == ["decelerate"] * 25
    assert all(p == "braking" for p in phases[50:])
    assert phase_at(CYCLE_S - 1e-9) == "decelerate" and phase_at(CYCLE_S) == "braking"
    assert shape_integral(5.0) == shape_integral(CYCLE_S)


def test_hold_has_no_motion() -> None:
    h = make_profile("hold", "high")
    assert h.axis == "none" and h.rate(0.3) == 0.0 and h.phase(0.3) == "holding"


def test_unknown_direction_is_an_error() -> None:
    with pytest.raises(ValueError):
        make_profile("up", "low")  # type: ignore[arg-type]
