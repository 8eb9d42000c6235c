"""The generator's NumPy parts: spacecraft mesh, trajectories, labels, ground-truth flow, options."""

from __future__ import annotations

import numpy as np
import pytest

from spacepose import geometry
from spacepose.config import ConfigError
from spacepose.synthetic import gtflow, labels, spacecraft, trajectories
from spacepose.synthetic.writer import GeneratorOptions, assign_splits, split_counts


def _edges(triangles: np.ndarray) -> dict:
    """Directed edges of (T, 3, 3) triangles keyed by rounded vertex coordinates -> count."""
    keys = np.round(triangles, 6)
    counts: dict = {}
    for tri in keys:
        for a, b in ((0, 1), (1, 2), (2, 0)):
            edge = (tuple(tri[a]), tuple(tri[b]))
            counts[edge] = counts.get(edge, 0) + 1
    return counts


@pytest.mark.parametrize(
    "mesh",
    [
        spacecraft.box((0.1, -0.2, 0.3), (0.6, 0.7, 0.8), 1),
        spacecraft.cylinder((0.0, 0.1, 0.0), (1.0, 0.0, 1.0), 0.07, 0.28, 1),
    ],
    ids=["box", "cylinder"],
)
def test_primitives_are_closed_and_outward(mesh):
    tris = mesh.triangles()
    counts = _edges(tris)
    # Closed and consistently wound: every directed edge once, its reverse once.
    assert all(n == 1 for n in counts.values())
    assert all((b, a) in counts for a, b in counts)
    # Outward counter-clockwise winding gives a positive signed volume (divergence theorem).
    volume = np.einsum("ti,ti->t", tris[:, 0], np.cross(tris[:, 1], tris[:, 2])).sum() / 6.0
    assert volume > 0
    # Stored normals agree with the winding.
    face = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    assert np.all(np.einsum("ti,ti->t", face, mesh.normals.reshape(-1, 3, 3).mean(axis=1)) > 0)


def test_box_volume_is_exact():
    tris = spacecraft.box((0.0, 0.0, 0.0), (0.6, 0.7, 0.8), 1).triangles()
    volume = np.einsum("ti,ti->t", tris[:, 0], np.cross(tris[:, 1], tris[:, 2])).sum() / 6.0
    assert volume == pytest.approx(0.6 * 0.7 * 0.8, rel=1e-6)


def test_proba2_keypoints_are_spread_mesh_vertices():
    model = spacecraft.proba2_model()
    assert model.keypoints.shape == (8, 3) and len(model.keypoint_names) == 8
    assert len(set(model.keypoint_names)) == 8
    vertices = model.mesh.positions.astype(np.float64)
    for point in model.keypoints:
        assert np.min(np.linalg.norm(vertices - point, axis=1)) < 1e-6  # a corner or tip of the mesh
    distances = np.linalg.norm(model.keypoints[:, None] - model.keypoints[None], axis=-1)
    assert distances[~np.eye(8, dtype=bool)].min() > 0.2
    centred = model.keypoints - model.keypoints.mean(axis=0)
    assert np.linalg.svd(centred, compute_uv=False)[-1] > 0.1  # not coplanar
    bus = model.mesh.positions[model.mesh.part_ids == spacecraft.BUS]
    assert np.allclose(bus.max(axis=0) - bus.min(axis=0), (0.6, 0.7, 0.8), atol=1e-6)
    assert set(np.unique(model.mesh.part_ids)) == set(model.parts)


@pytest.mark.parametrize("bin_name", trajectories.DISTANCE_BINS)
def test_trajectories_stay_in_their_bin_and_in_view(bin_name):
    limits = trajectories.TrajectoryLimits(max_a=0.25, max_b=0.15)
    lo, hi = trajectories.bin_interval(bin_name, limits.range_m, limits.thresholds_m)
    rng = np.random.default_rng(3)
    for kind in ("spline", "helix"):
        traj = trajectories.sample_trajectory(rng, 20.0, bin_name, limits, kind=kind)
        times = np.linspace(0.0, 20.0, 201)
        q, t = traj.pose_at(times)
        ranges = np.linalg.norm(t, axis=1)
        assert np.all(ranges >= lo - 1e-9) and np.all(ranges <= hi + 1e-9)
        assert all(trajectories.distance_bin(r, limits.thresholds_m) == bin_name for r in ranges[ranges < hi])
        assert np.all(np.abs(t[:, 0] / t[:, 2]) <= limits.max_a + 1e-9)
        assert np.all(np.abs(t[:, 1] / t[:, 2]) <= limits.max_b + 1e-9)
        # Smooth: at 10 Hz the step changes slowly (second differences far below first ones).
        step = np.diff(t, axis=0)
        assert np.abs(np.diff(step, axis=0)).max() < 0.2 * np.abs(step).max() + 1e-6
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0)


def test_tumble_rate_matches_configuration():
    rng = np.random.default_rng(0)
    tumble = trajectories.sample_tumble(rng, (4.0, 4.0))
    q = tumble.at(np.array([0.0, 0.1]))
    relative = geometry.quat_multiply(geometry.quat_conjugate(q[0]), q[1])
    angle = np.degrees(np.linalg.norm(geometry.quat_to_rotvec(relative)))
    # Spin 4 deg/s plus a precession of at most half of it: 0.1 s turns between 0.2 and 0.6 deg.
    assert 0.2 <= angle <= 0.6 + 1e-9
    assert np.degrees(tumble.spin_rate) == pytest.approx(4.0)


def test_helix_share_follows_the_option():
    rng = np.random.default_rng(1)
    limits = trajectories.TrajectoryLimits(helix_fraction=0.2)
    kinds = [trajectories.sample_trajectory(rng, 5.0, "mid", limits).kind for _ in range(400)]
    assert 0.14 < kinds.count("helix") / 400 < 0.26


def test_keypoint_visibility_against_depth():
    depth = np.zeros((20, 20), dtype=np.float32)
    depth[5:15, 5:15] = 5.0  # a wall at 5 m
    uv = np.array([[10.0, 10.0], [10.0, 10.0], [10.0, 10.0], [2.0, 2.0], [-3.0, 4.0], [10.0, 10.0]])
    z = np.array([5.0, 7.0, 4.0, 9.0, 5.0, -1.0])
    visible = labels.keypoint_visibility(uv, z, depth)
    # on the wall; behind it (occluded); in front; over background; outside the image; behind camera
    assert visible.tolist() == [True, False, True, True, False, False]


def test_mask_bbox_encloses_pixels_by_their_edges():
    mask = np.zeros((10, 12), dtype=bool)
    mask[2:5, 3:9] = True
    np.testing.assert_array_equal(labels.mask_bbox(mask), [2.5, 1.5, 8.5, 4.5])
    assert labels.mask_bbox(np.zeros((4, 4), bool)) is None


def _plane_depth(K: np.ndarray, z: float, shape: tuple[int, int]) -> np.ndarray:
    depth = np.zeros(shape, dtype=np.float32)
    depth[10:30, 12:40] = z
    return depth


def test_rigid_flow_of_a_translation_is_exact():
    K = np.array([[100.0, 0.0, 24.5], [0.0, 110.0, 19.5], [0.0, 0.0, 1.0]])
    depth = _plane_depth(K, 5.0, (40, 50))
    part = (depth > 0).astype(np.uint8)
    q = np.array([0.0, 0.0, 0.0, 1.0])
    pose_t, pose_n = (q, np.array([0.0, 0.0, 5.0])), (q, np.array([0.1, -0.05, 5.0]))
    # The neighbour sees the same plane shifted by the flow: render it by shifting the mask.
    du, dv = 100.0 * 0.1 / 5.0, 110.0 * -0.05 / 5.0
    depth_n = np.zeros_like(depth)
    depth_n[10 + int(round(dv)) : 30 + int(round(dv)), 12 + int(round(du)) : 40 + int(round(du))] = 5.0
    flow, valid = gtflow.rigid_flow(depth, part, pose_t, pose_n, K, depth_n, (depth_n > 0).astype(np.uint8))
    on = depth > 0
    np.testing.assert_allclose(flow[on, 0], du, atol=1e-4)
    np.testing.assert_allclose(flow[on, 1], dv, atol=1e-4)
    assert np.all(flow[~on] == 0) and not valid[~on].any()
    assert valid[on].mean() > 0.9


def test_rigid_flow_marks_occlusion_invalid():
    K = np.array([[100.0, 0.0, 24.5], [0.0, 100.0, 19.5], [0.0, 0.0, 1.0]])
    depth = _plane_depth(K, 5.0, (40, 50))
    part = (depth > 0).astype(np.uint8)
    q = np.array([0.0, 0.0, 0.0, 1.0])
    pose = (q, np.array([0.0, 0.0, 5.0]))
    occluder = depth.copy()
    occluder[15:25, 20:30] = 3.0  # something nearer covers part of the plane in the neighbour
    flow, valid = gtflow.rigid_flow(depth, part, pose, pose, K, occluder, part)
    assert not valid[15:25, 20:30].any()
    assert valid[10:15, 12:40].all()
    assert np.abs(flow).max() < 1e-4  # identical poses: no motion


def test_rigid_flow_of_a_rotation_matches_projection():
    K = np.array([[120.0, 0.0, 24.5], [0.0, 120.0, 19.5], [0.0, 0.0, 1.0]])
    depth = _plane_depth(K, 6.0, (40, 50))
    part = (depth > 0).astype(np.uint8)
    q_t = geometry.quat_from_axis_angle(np.array([0.3, 1.0, 0.2]), 0.4)
    q_n = geometry.quat_from_axis_angle(np.array([0.3, 1.0, 0.2]), 0.45)
    t_t, t_n = np.array([0.2, -0.1, 6.0]), np.array([0.25, -0.1, 6.1])
    flow, _ = gtflow.rigid_flow(depth, part, (q_t, t_t), (q_n, t_n), K, depth, part)
    rows, cols = np.nonzero(depth > 0)
    cam = np.stack([cols, rows, np.ones_like(cols)], 1) @ np.linalg.inv(K).T * 6.0
    body = (cam - t_t) @ geometry.quat_to_matrix(q_t)  # R^T (p - t)
    expected = geometry.project_points(q_n, t_n, body, K) - np.stack([cols, rows], 1)
    np.testing.assert_allclose(flow[rows, cols], expected, atol=1e-3)


def test_split_counts_known_answers():
    assert split_counts(10, (70, 15, 15)) == [7, 2, 1]
    assert split_counts(3, (70, 15, 15)) == [1, 1, 1]
    assert split_counts(5, (100, 0, 0)) == [5, 0, 0]
    assert split_counts(300, (70, 15, 15)) == [210, 45, 45]
    assert assign_splits(4, (50, 25, 25)) == {"train": ["RT000", "RT001"], "val": ["RT002"], "test": ["RT003"]}
    assert list(assign_splits(2, (1, 0, 1))) == ["train", "test"]


@pytest.mark.parametrize(
    "change",
    [
        {"sequences": 0},
        {"background": "moon"},
        {"lighting": "dim"},
        {"extras": ("depth", "normals")},
        {"splits": (0.0, 0.0, 0.0)},
        {"range_m": (12.0, 3.5)},
        {"distance_thresholds_m": (2.0, 9.0)},
        {"gap": 0},
        {"height": 8},
    ],
)
def test_bad_options_raise_config_error_naming_the_key(change):
    key = next(iter(change))
    with pytest.raises(ConfigError, match=key):
        GeneratorOptions(**change).validate()


def test_camera_puts_the_principal_point_at_the_centre():
    cam = GeneratorOptions(width=1280, height=720, horizontal_fov_deg=55.0).camera()
    assert cam.K[0, 2] == 639.5 and cam.K[1, 2] == 359.5
    corner = np.array([[np.tan(np.radians(27.5)), 0.0, 1.0]])
    assert geometry.project_camera_points(corner, cam.K)[0, 0] == pytest.approx(1279.5)
    assert not np.any(cam.dist)


def test_npz_extras_do_not_depend_on_the_clock(monkeypatch):
    import io
    import time

    from spacepose.synthetic import writer

    arrays = {"flow": np.arange(24, dtype=np.float32).reshape(2, 6, 2), "valid": np.eye(2, 6, dtype=bool)}
    first = writer._encode_npz(**arrays)
    real_time = time.time
    monkeypatch.setattr(time, "time", lambda: real_time() + 86400.0 * 400)  # a year later
    assert writer._encode_npz(**arrays) == first
    with np.load(io.BytesIO(first)) as data:
        np.testing.assert_array_equal(data["flow"], arrays["flow"])
        np.testing.assert_array_equal(data["valid"], arrays["valid"])
