"""A fleet of procedural spacecraft: one per sequence, their own keypoints, read back per sequence,
posed with their own points."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from spacepose.config import ConfigError, load_config
from spacepose.data.neutral import read_neutral, write_points_json
from spacepose.data.records import DataError
from spacepose.geometry import project_points
from spacepose.inference.annotated import solve_all
from spacepose.synthetic.fleet import (
    KEYPOINT_DIRECTIONS,
    MIN_SEPARATION,
    extreme_keypoints,
    fleet_spacecraft,
    keypoint_name,
)
from spacepose.synthetic.spacecraft import box
from spacepose.synthetic.writer import GeneratorOptions, generate_dataset


def _tiny(**changes) -> GeneratorOptions:
    return GeneratorOptions(**{"sequences": 4, "frames": 2, "width": 96, "height": 72, "seed": 5, "workers": 1,
                               "splits": (2.0, 1.0, 1.0), "fleet": 3, **changes})


@pytest.fixture(scope="module")
def fleet(tmp_path_factory) -> Path:
    return generate_dataset(tmp_path_factory.mktemp("fleet") / "data", _tiny(), progress=False)


def test_a_box_gives_its_eight_corners_in_octant_order():
    corners = box((0.0, 0.0, 0.0), (2.0, 4.0, 6.0), 1).positions
    points = extreme_keypoints(corners, 8)
    expected = KEYPOINT_DIRECTIONS[:8] * np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(points, expected, atol=1e-6)
    assert keypoint_name(KEYPOINT_DIRECTIONS[1]) == "extreme_pxpymz" and keypoint_name(KEYPOINT_DIRECTIONS[8]) == "extreme_px"


def test_members_are_a_pure_function_of_seed_and_index_and_differ():
    a, b, other = fleet_spacecraft(3, 7), fleet_spacecraft(3, 7), fleet_spacecraft(3, 8)
    assert a.mesh.positions.tobytes() == b.mesh.positions.tobytes()
    np.testing.assert_array_equal(a.keypoints, b.keypoints)
    assert a.mesh.positions.shape != other.mesh.positions.shape or not np.allclose(a.keypoints, other.keypoints)


@pytest.mark.parametrize("index", range(12))
def test_members_keypoints_lie_on_the_mesh_apart_and_the_size_is_in_range(index):
    model = fleet_spacecraft(0, index)
    vertices = model.mesh.positions.astype(np.float64)
    assert 0.75 <= model.bounding_radius <= 1.6 + 1e-6
    assert all(np.isclose(vertices, p, atol=1e-6).all(axis=1).any() for p in model.keypoints)  # mesh vertices
    gaps = np.linalg.norm(model.keypoints[:, None] - model.keypoints[None], axis=2)[np.triu_indices(8, 1)]
    assert gaps.min() > 0.0
    diameter = np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0))
    assert np.mean(gaps >= MIN_SEPARATION * diameter) > 0.9
    assert max(model.parts) < 16 and len(np.unique(model.mesh.part_ids)) >= 2


def test_every_sequence_reads_back_its_own_points_and_labels_are_their_projection(fleet):
    dataset = read_neutral(fleet)
    assert not dataset.one_spacecraft
    sequences = [s for split in ("train", "val", "test") for s in dataset.split(split)]
    for index, sequence in enumerate(sorted(sequences, key=lambda s: s.name)):
        expected = fleet_spacecraft(5, index % 3).keypoints  # four sequences, three spacecraft
        np.testing.assert_allclose(sequence.keypoints_3d, expected, atol=1e-6)
        np.testing.assert_allclose(dataset.points_of(sequence), expected, atol=1e-6)
        for frame in sequence.frames:
            uv = project_points(frame.q, frame.t, expected, dataset.camera.K, dataset.camera.dist)
            np.testing.assert_allclose(frame.keypoints_2d, uv, atol=1e-3)
    info = json.loads((fleet / "dataset.json").read_text())
    assert info["generator"]["model"] == "fleet" and info["generator"]["options"]["fleet"] == 3


def test_pnp_uses_each_frames_own_spacecraft(fleet):
    dataset = read_neutral(fleet)
    frames = [(i, f) for i, s in enumerate(dataset.split("train")) for f in s.frames]
    sequence_index = np.array([i for i, _ in frames])
    keypoints = np.stack([f.keypoints_2d for _, f in frames])
    boxes = np.tile([0.0, 0.0, 96.0, 72.0], (len(frames), 1))
    cfg = load_config("cpu")
    poses = solve_all(keypoints, np.ones(keypoints.shape[:2]), boxes, dataset, "train", sequence_index, cfg)
    assert poses.success.all()
    np.testing.assert_allclose(poses.t, np.stack([f.t for _, f in frames]), atol=1e-3)


def test_a_sequence_points_file_with_other_names_is_refused_naming_it(fleet, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(fleet, copy)
    points = fleet_spacecraft(5, 0).keypoints
    write_points_json(copy / "points" / "RT000.json", points, [f"p{i}" for i in range(len(points))])
    with pytest.raises(DataError, match=r"RT000\.json: keypoints \['p0'.*expected points\.json's"):
        read_neutral(copy)


def test_a_fleet_and_a_mesh_are_refused_together():
    with pytest.raises(ConfigError, match="generator option fleet = 3; expected 0 with a mesh"):
        dataclasses.replace(_tiny(), model="craft.glb").validate()
    with pytest.raises(ConfigError, match="generator option fleet = -1; expected a number of spacecraft"):
        dataclasses.replace(_tiny(), fleet=-1).validate()


def test_the_default_record_does_not_mention_the_fleet():
    assert "fleet" not in GeneratorOptions().to_json() and _tiny().to_json()["fleet"] == 3


def test_validate_data_checks_each_sequence_against_its_own_points(fleet):
    from spacepose.data.validate import validate_dataset

    report = validate_dataset(read_neutral(fleet))
    assert report.ok, report.problems
    assert report.summary["splits"]["train"]["keypoints_2d"]["max_px"] < 1e-2
