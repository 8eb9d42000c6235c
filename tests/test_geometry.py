"""Geometry: quaternion algebra, projection round trips, boxes, sight lines, against OpenCV and hand values."""

import cv2
import numpy as np
import pytest

from spacepose import geometry as g


def random_quats(n: int, rng: np.random.Generator) -> np.ndarray:
    return g.quat_normalize(rng.normal(size=(n, 4)))


def test_identity_and_known_rotation():
    assert np.allclose(g.quat_to_matrix([0, 0, 0, 1]), np.eye(3))
    # 90 deg about z maps x to y.
    q = g.quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.pi / 2)
    assert np.allclose(g.quat_to_matrix(q) @ [1, 0, 0], [0, 1, 0])


def test_matrix_round_trip_and_sign():
    rng = np.random.default_rng(0)
    q = random_quats(200, rng)
    back = g.matrix_to_quat(g.quat_to_matrix(q))
    # q and -q are the same rotation; matrix_to_quat returns w >= 0.
    assert np.all(back[:, 3] >= 0)
    assert np.allclose(np.abs(np.sum(back * q, axis=1)), 1.0, atol=1e-12)
    assert np.allclose(g.quat_to_matrix(-q), g.quat_to_matrix(q))


def test_matches_scipy_convention():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(1)
    q = random_quats(50, rng)
    assert np.allclose(g.quat_to_matrix(q), Rotation.from_quat(q).as_matrix(), atol=1e-12)


def test_composition_and_inverse():
    rng = np.random.default_rng(2)
    a, b = random_quats(20, rng), random_quats(20, rng)
    assert np.allclose(g.quat_to_matrix(g.quat_multiply(a, b)), g.quat_to_matrix(a) @ g.quat_to_matrix(b))
    ident = g.quat_multiply(a, g.quat_inverse(a))
    assert np.allclose(ident, np.tile([0, 0, 0, 1.0], (20, 1)), atol=1e-12)


def test_rotvec_matches_rodrigues():
    rng = np.random.default_rng(3)
    for q in random_quats(20, rng):
        rv = g.quat_to_rotvec(q)
        R, _ = cv2.Rodrigues(rv)
        assert np.allclose(R, g.quat_to_matrix(q), atol=1e-10)
        assert np.allclose(np.abs(np.dot(g.rotvec_to_quat(rv), q)), 1.0)
    assert np.allclose(g.quat_to_rotvec([0, 0, 0, 1.0]), 0.0)


def test_normalize_rejects_zero_and_nan():
    with pytest.raises(ValueError):
        g.quat_normalize([0, 0, 0, 0])
    with pytest.raises(ValueError):
        g.quat_normalize([np.nan, 0, 0, 1])


@pytest.mark.parametrize("dist", [None, [0.1, -0.05, 0.001, -0.002, 0.01], [0.1, -0.05, 0.001, -0.002, 0.01, 0.02, 0.0, 0.003]])
def test_projection_matches_opencv(dist):
    rng = np.random.default_rng(4)
    K = np.array([[1745.86, 0, 737.27], [0, 1745.86, 528.47], [0, 0, 1.0]])
    points = rng.uniform(-0.5, 0.5, size=(8, 3))
    q = random_quats(5, rng)
    t = np.column_stack([rng.uniform(-0.5, 0.5, (5, 2)), rng.uniform(4, 10, 5)])
    uv = g.project_points(q, t, points, K, dist)
    assert uv.shape == (5, 8, 2)
    for i in range(5):
        ref, _ = cv2.projectPoints(points, g.quat_to_rotvec(q[i]), t[i], K, None if dist is None else np.array(dist))
        assert np.allclose(uv[i], ref.reshape(-1, 2), atol=1e-9)


def test_undistort_inverts_distortion():
    K = np.array([[800, 0, 320], [0, 800, 240], [0, 0, 1.0]])
    dist = np.array([0.05, -0.02, 0.001, 0.0005, 0.0])
    cam = np.array([[0.1, -0.05, 5.0], [-0.3, 0.2, 6.0]])
    distorted = g.project_camera_points(cam, K, dist)
    ideal = g.project_camera_points(cam, K, None)
    assert np.allclose(g.undistort_pixels(distorted, K, dist), ideal, atol=1e-4)


def test_bounding_box_and_mask():
    uv = np.array([[[0, 0], [10, 5], [3, 20]], [[1, 1], [2, 2], [3, 3]]], dtype=float)
    assert np.allclose(g.bounding_box(uv), [[0, 0, 10, 20], [1, 1, 3, 3]])
    box = g.bounding_box(uv, mask=np.array([[True, True, False], [False, False, False]]))
    assert np.allclose(box[0], [0, 0, 10, 5])
    assert np.all(np.isnan(box[1]))
    assert np.isclose(g.box_diagonal(np.array([0, 0, 3, 4.0])), 5.0)


def test_a_triangle_hides_only_the_points_behind_it():
    # A 2 x 2 m square (two triangles) 5 m in front of the camera, facing it.
    square = np.array([[[-1, -1, 5], [1, -1, 5], [1, 1, 5]], [[-1, -1, 5], [1, 1, 5], [-1, 1, 5]]], dtype=float)
    points = np.array([[0.2, 0.3, 8.0],    # behind its middle: hidden
                       [1.0, 0.0, 10.0],   # far behind it, off its axis (the line meets z = 5 at x = 0.5): hidden
                       [3.0, 0.0, 8.0],    # beside it: seen
                       [0.0, 0.0, 4.0],    # in front of it: seen
                       [0.5, 0.5, 5.0]])   # on it, with a reach short of the surface: seen
    blocked = g.sight_lines_blocked(points, square, reach=np.full(5, 0.99))
    np.testing.assert_array_equal(blocked, [True, True, False, False, False])
    reversed_faces = square[:, ::-1]  # either side facing the camera blocks
    np.testing.assert_array_equal(g.sight_lines_blocked(points, reversed_faces, 0.99), blocked)
    chunked = g.sight_lines_blocked(points, square, np.full(5, 0.99), chunk=1)
    np.testing.assert_array_equal(chunked, blocked)


def test_inside_image_is_the_pixel_edges():
    uv = np.array([[-0.5, -0.5], [159.49, 119.49], [159.5, 0.0], [0.0, -0.51], [np.nan, 3.0]])
    np.testing.assert_array_equal(g.inside_image(uv, 160, 120), [True, True, False, False, False])
