"""The terrain frame of a scan: z is the plane's normal, turned towards the sensor (the input origin),
the origin is the centroid, x is the input x laid on the plane, and the transform goes both ways."""

from __future__ import annotations

import json

import numpy as np
import pytest

from controller.ground.frame import TerrainFrame, regression_frame
from controller.terrain import TerrainError


def _rx(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])


def _plane(tilt_deg: float, centre: np.ndarray, about=_rx) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact points of a 0.4 m square board, level then tilted, centred on ``centre``; with its two
    in-plane edge directions."""
    u, v = about(tilt_deg) @ [1.0, 0.0, 0.0], about(tilt_deg) @ [0.0, 1.0, 0.0]
    a, b = np.meshgrid(np.linspace(-0.2, 0.2, 21), np.linspace(-0.2, 0.2, 17), indexing="ij")
    pts = centre + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v
    return pts, u, v


@pytest.mark.parametrize("tilt_deg", [30.0, 60.0, 90.0])
def test_a_tilted_board_or_a_wall_comes_back_level(tilt_deg):
    normal_built = _rx(tilt_deg) @ [0.0, 0.0, 1.0]
    centre = -0.7 * normal_built + _rx(tilt_deg) @ [0.05, -0.02, 0.0]  # the sensor (origin) 0.7 m off the face
    pts, _, _ = _plane(tilt_deg, centre)
    frame = regression_frame(pts)
    # independent reference: the normal as the cross product of two edges of the board as built
    reference = np.cross(pts[17] - pts[0], pts[1] - pts[0])
    reference /= np.linalg.norm(reference)
    reference *= np.sign(reference @ -pts.mean(axis=0))  # facing the sensor at the input origin
    np.testing.assert_allclose(frame.rotation[:, 2], reference, atol=1e-6)
    np.testing.assert_allclose(frame.rotation[:, 2], normal_built, atol=1e-6)
    np.testing.assert_allclose(frame.origin_input_m, pts.mean(axis=0), atol=1e-12)
    np.testing.assert_allclose(frame.rotation[:, 0], [1.0, 0.0, 0.0], atol=1e-9)  # x is already in the plane
    terrain = frame.to_terrain(pts)
    assert np.abs(terrain[:, 2]).max() < 1e-9  # all heights ~0: the board is level in its frame
    assert frame.normal_tilt_deg == pytest.approx(tilt_deg, abs=1e-6)


def test_x_is_the_input_x_projected_on_the_plane():
    def ry(deg):
        a = np.radians(deg)
        return np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])

    pts, _, _ = _plane(40.0, np.array([0.1, 0.2, -0.9]), about=lambda d: ry(d) @ _rx(25.0))
    frame = regression_frame(pts)
    n = frame.rotation[:, 2]
    expected = np.array([1.0, 0.0, 0.0]) - n[0] * n
    np.testing.assert_allclose(frame.rotation[:, 0], expected / np.linalg.norm(expected), atol=1e-12)
    np.testing.assert_allclose(frame.rotation[:, 1], np.cross(n, frame.rotation[:, 0]), atol=1e-12)
    np.testing.assert_allclose(frame.rotation.T @ frame.rotation, np.eye(3), atol=1e-12)
    assert np.linalg.det(frame.rotation) == pytest.approx(1.0)


def test_the_normal_faces_the_sensor_at_the_input_origin():
    below, _, _ = _plane(30.0, np.array([0.0, 0.3, 0.6]))  # board above the sensor: it sees the underside
    n = regression_frame(below).rotation[:, 2]
    assert n @ -below.mean(axis=0) > 0
    assert n[2] < 0  # facing down, towards the sensor, though that is away from the input's +z


def test_with_the_origin_on_the_plane_the_normal_points_up_then_along_y_then_x():
    through_origin, _, _ = _plane(30.0, np.zeros(3))
    assert regression_frame(through_origin).rotation[2, 2] > 0  # towards +z
    wall_x0 = np.column_stack([np.zeros(30), np.linspace(-1, 1, 30), np.tile([0.0, 0.5, 1.0], 10)])
    frame = regression_frame(wall_x0 - [0.0, 0.0, 0.5])  # the plane x = 0, through the origin
    np.testing.assert_allclose(frame.rotation[:, 2], [1.0, 0.0, 0.0], atol=1e-12)  # +x, the last resort
    np.testing.assert_allclose(frame.rotation[:, 0], [0.0, 1.0, 0.0], atol=1e-12)  # input x is the normal: y
    np.testing.assert_allclose(frame.rotation[:, 1], [0.0, 0.0, 1.0], atol=1e-12)


def test_to_input_undoes_to_terrain():
    rng = np.random.default_rng(5)
    pts, _, _ = _plane(60.0, np.array([0.2, -0.4, 1.1]))
    frame = regression_frame(pts + rng.normal(0.0, 0.001, pts.shape))
    p = rng.uniform(-2.0, 2.0, (100, 3))
    np.testing.assert_allclose(frame.to_input(frame.to_terrain(p)), p, atol=1e-12)
    np.testing.assert_allclose(frame.to_terrain(frame.to_input(p)), p, atol=1e-12)


def test_as_dict_is_json_with_rows_origin_and_tilt():
    pts, _, _ = _plane(60.0, np.array([0.0, 0.6, 0.4]))
    frame = regression_frame(pts)
    d = json.loads(json.dumps(frame.as_dict()))
    np.testing.assert_allclose(np.array(d["rotation_rows"]), frame.rotation)
    np.testing.assert_allclose(d["origin_input_m"], frame.origin_input_m)
    assert d["normal_tilt_deg"] == pytest.approx(60.0, abs=1e-6)
    assert TerrainFrame.identity().as_dict()["normal_tilt_deg"] == 0.0


def test_points_on_a_line_have_no_plane():
    line = np.outer(np.linspace(0.0, 1.0, 10), [1.0, 2.0, 3.0])
    with pytest.raises(TerrainError, match="on a line"):
        regression_frame(line)
    with pytest.raises(TerrainError, match="at least 3 points"):
        regression_frame(line[:2])


def test_a_frame_must_be_a_rotation():
    with pytest.raises(TerrainError, match="orthonormal"):
        TerrainFrame(np.diag([1.0, 1.0, -1.0]), np.zeros(3))
