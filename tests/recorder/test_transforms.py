"""The frame conventions of shared/transforms.py against the camera's own body -> NED rotation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.camera.render import rotation_ned_from_body
from shared import transforms

C_ENU_NED = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]], float)
C_FRD_FLU = np.diag([1.0, -1.0, -1.0])


def matrix(q: transforms.Quat) -> np.ndarray:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@pytest.mark.parametrize("euler", [(0, 0, 0), (0, 0, math.pi / 2), (0.1, -0.2, 2.5), (-0.3, 0.4, -1.0)])
def test_body_pose_is_the_simulators_rotation_in_enu_flu(euler: tuple[float, float, float]) -> None:
    position, q = transforms.body_pose((1.0, 2.0, 3.0), euler)
    assert position == (2.0, 1.0, -3.0)
    assert math.isclose(sum(c * c for c in q), 1.0, rel_tol=1e-12)
    expected = C_ENU_NED @ rotation_ned_from_body(euler) @ C_FRD_FLU
    assert np.allclose(matrix(q), expected, atol=1e-12)


def test_heading_east_points_the_body_x_axis_along_enu_x() -> None:
    _, q = transforms.body_pose((0, 0, 0), (0.0, 0.0, math.pi / 2))
    assert np.allclose(matrix(q) @ [1, 0, 0], [1, 0, 0], atol=1e-12)  # forward = east
    assert np.allclose(matrix(q) @ [0, 0, 1], [0, 0, 1], atol=1e-12)  # FLU up = world up


def test_camera_mount_is_optical_and_sonar_is_a_hook() -> None:
    (cam,) = transforms.sensor_mounts("auv0", (0.2, 0.1, 0.05))
    t = cam.transform("auv0")
    assert (t.parent, t.child) == ("auv0/base_link", "auv0/camera")
    assert t.translation == (0.2, -0.1, -0.05)
    r = matrix(t.rotation)
    assert np.allclose(r @ [0, 0, 1], [1, 0, 0])  # optical z looks forward
    assert np.allclose(r @ [1, 0, 0], [0, -1, 0])  # optical x is to the right
    assert np.allclose(r @ [0, 1, 0], [0, 0, -1])  # optical y is down
    mounts = transforms.sensor_mounts("auv0", (0.2, 0, 0), (0.3, 0.0, 0.1))
    assert [m.frame for m in mounts] == ["auv0/camera", "auv0/sonar"]
    assert mounts[1].transform("auv0").rotation == transforms.IDENTITY
