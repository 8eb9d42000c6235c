"""Look-alike attitudes: a symmetric keypoint set gives its symmetries, a generic one none, and a
look-alike pose puts each keypoint where the pose puts its relabelled twin."""

from __future__ import annotations

import numpy as np

from spacepose.geometry import project_points, quat_from_axis_angle
from spacepose.tracking import find_lookalikes, lookalike_pose, lookalikes_from_config

BOX = np.array([[x * 1.0, y * 0.6, z * 0.3] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) + [0.2, -0.1, 0.05]
K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])


def test_a_box_has_its_three_half_turns_and_a_cube_its_23_rotations():
    found = find_lookalikes(BOX)
    assert len(found) == 3 and all(abs(f.angle_deg - 180) < 1e-6 and f.residual_m < 1e-9 for f in found)
    # Half turns about the box's x, y and z axes: diagonals (1, -1, -1), (-1, 1, -1), (-1, -1, 1).
    assert sorted(tuple(int(v) for v in np.round(np.diag(f.rotation))) for f in found) == [
        (-1, -1, 1), (-1, 1, -1), (1, -1, -1)]
    cube = 0.5 * np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    assert len(find_lookalikes(cube)) == 23  # the rotation group of the cube, less the identity


def test_a_generic_set_has_none():
    rng = np.random.default_rng(0)
    assert find_lookalikes(rng.normal(size=(10, 3))) == []


def test_a_lookalike_pose_projects_the_relabelled_keypoints():
    q = quat_from_axis_angle(np.array([0.3, 1.0, -0.2]), 0.7)
    t = np.array([0.3, -0.2, 9.0])
    for lookalike in find_lookalikes(BOX):
        q2, t2 = lookalike_pose(q, t, lookalike, BOX)
        np.testing.assert_allclose(project_points(q2, t2, BOX, K), project_points(q, t, BOX, K)[lookalike.permutation],
                                   atol=1e-9)


def test_configured_rotations_get_their_relabelling_and_residual():
    [half_turn] = lookalikes_from_config([[180.0, 0.0, 0.0]], BOX)
    assert half_turn.residual_m < 1e-9 and abs(half_turn.angle_deg - 180) < 1e-9
    [quarter] = lookalikes_from_config([[0.0, 0.0, 90.0]], BOX)
    assert quarter.residual_m > 0.1  # a box is not symmetric under a quarter turn about z
