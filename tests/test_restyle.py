"""``spacepose restyle``: only the images change, the same seed gives the same bytes whatever the
workers, the polygon looks draw the spacecraft at its labelled pose, bad input is one clear line."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from data_fixtures import small_camera, write_neutral_fixture

from spacepose.data.neutral import read_neutral
from spacepose.data.records import DataError, Frame
from spacepose.geometry import bounding_box, project_points
from spacepose.synthetic import restyle
from spacepose.synthetic.spacecraft import proba2_model

SPLITS = {"train": ["RT000"], "test": ["RT001", "RT002"]}
UNCHANGED = ("train.csv", "test.csv", "camera.json", "points.json", "splits/train.txt", "splits/test.txt")


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("source")
    write_neutral_fixture(root, splits=SPLITS, num_frames=3)
    return root


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _restyled(source: Path, out: Path, look: str, seed: int = 0, workers: int = 1) -> Path:
    return restyle.restyle_dataset(source, out, look, seed=seed, workers=workers, progress=False)


@pytest.mark.parametrize("look", restyle.LOOKS)
def test_only_the_chosen_splits_images_change(source, tmp_path, look):
    out = _restyled(source, tmp_path / look, look)
    before, after = _files(source), _files(out)
    assert set(before) == set(after)
    for name in UNCHANGED:
        assert after[name] == before[name], name
    dataset = read_neutral(source)
    for sequence in dataset.split("train"):
        for frame in sequence.frames:
            rel = f"images/{frame.sequence}/{frame.filename}"
            assert after[rel] == before[rel]
    for sequence in dataset.split("test"):
        for frame in sequence.frames:
            rel = f"images/{frame.sequence}/{frame.filename}"
            old, new = cv2.imread(str(source / rel)), cv2.imread(str(out / rel))
            assert new is not None and new.shape == old.shape
            assert np.abs(new.astype(int) - old.astype(int)).mean() > 5
    info_before, info_after = json.loads(before["dataset.json"]), json.loads(after["dataset.json"])
    entry = info_after.pop("restyle")
    assert info_after == info_before
    assert entry["look"] == look and entry["seed"] == 0 and entry["splits"] == ["test"]
    assert sorted(entry["sequences"]) == ["RT001", "RT002"]
    # The labels read back identically.
    again = read_neutral(out)
    for split in SPLITS:
        for a, b in zip(dataset.split(split), again.split(split)):
            for fa, fb in zip(a.frames, b.frames):
                assert np.array_equal(fa.q, fb.q) and np.array_equal(fa.keypoints_2d, fb.keypoints_2d)


@pytest.mark.parametrize("look", ["polygons", "camera"])
def test_same_seed_same_bytes_with_one_or_two_workers(source, tmp_path, look):
    one = _files(_restyled(source, tmp_path / "one", look, seed=7, workers=1))
    two = _files(_restyled(source, tmp_path / "two", look, seed=7, workers=2))
    assert one == two
    other = _files(_restyled(source, tmp_path / "other", look, seed=8, workers=1))
    image = "images/RT001/img000_RT001.png"
    assert other[image] != one[image]


def test_draws_do_not_depend_on_the_other_splits(source, tmp_path):
    only_test = _files(_restyled(source, tmp_path / "a", "polygons-hard"))
    both = _files(restyle.restyle_dataset(source, tmp_path / "b", "polygons-hard", splits="train,test", progress=False,
                                          workers=1))
    assert both["images/RT002/img001_RT002.png"] == only_test["images/RT002/img001_RT002.png"]
    assert both["images/RT000/img000_RT000.png"] != only_test["images/RT000/img000_RT000.png"]


def test_polygons_draws_the_spacecraft_at_its_projected_keypoints(source, tmp_path):
    out = _restyled(source, tmp_path / "poly", "polygons")
    dataset = read_neutral(out)
    keypoints = proba2_model().keypoints
    for sequence in dataset.split("test"):
        for frame in sequence.frames:
            grey = cv2.imread(str(frame.image_path), cv2.IMREAD_GRAYSCALE).astype(np.float64)
            uv = project_points(frame.q, frame.t, keypoints, dataset.camera.K, dataset.camera.dist)
            x0, y0, x1, y1 = np.round(bounding_box(uv)).astype(int)
            inside = np.zeros(grey.shape, bool)
            inside[max(y0, 0):y1 + 1, max(x0, 0):x1 + 1] = True
            assert inside.mean() < 0.5  # the box is a part of the image
            assert grey[inside].mean() > grey[~inside].mean() + 10
    entry = json.loads((out / "dataset.json").read_text())["restyle"]
    assert entry["points_match_model"] is False  # the fixture's keypoints are a cube's


def test_polygon_renderer_culls_back_faces_and_draws_on_the_background():
    model = restyle.polygon_model()
    assert model.piece.max() + 1 == 18  # the Proba-2-like model's boxes and cylinders, each convex
    camera = small_camera(256, 192)
    q, t = np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, 0.0, 6.0])
    uv, normal, part = restyle.visible_triangles(model, q, t, camera)
    assert 0.3 * len(model.triangles) < len(uv) < 0.7 * len(model.triangles)  # closed pieces: about half face us
    frame = Frame(Path("unused.png"), "RT000", 0, 0.0, q, t)
    background = np.zeros((camera.height, camera.width, 3), np.uint8)
    rgb = restyle.render_polygons(frame, camera, restyle.sequence_draws(0, 0, "polygons"), background, model.albedo)
    assert rgb.shape == background.shape and rgb.dtype == np.uint8
    assert rgb[camera.height // 2, camera.width // 2].max() > 0 and not rgb[:5, :5].any()


def test_unknown_look_and_not_a_dataset_are_one_clear_line(source, tmp_path, capsys):
    from spacepose.cli import main

    assert main(["restyle", "--data", str(source), "--out", str(tmp_path / "x"), "--look", "watercolour"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--look" in err and all(look in err for look in restyle.LOOKS)
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["restyle", "--data", str(empty), "--out", str(tmp_path / "y"), "--look", "camera"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--data" in err and "dataset.json" in err
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_bad_splits_and_out_are_refused(source, tmp_path):
    with pytest.raises(DataError, match="--split"):
        restyle.restyle_dataset(source, tmp_path / "a", "camera", splits="val", progress=False)
    with pytest.raises(DataError, match="--out"):
        restyle.restyle_dataset(source, source / "inside", "camera", progress=False)
    full = tmp_path / "full"
    full.mkdir()
    (full / "x").write_text("x")
    with pytest.raises(DataError, match="not empty"):
        restyle.restyle_dataset(source, full, "camera", progress=False)


def test_polygon_looks_need_poses_the_camera_look_does_not(tmp_path):
    root = tmp_path / "unlabelled"
    write_neutral_fixture(root, splits=SPLITS, num_frames=2, unlabelled_splits=("test",))
    with pytest.raises(DataError, match="need a pose"):
        restyle.restyle_dataset(root, tmp_path / "poly", "polygons", progress=False)
    assert not (tmp_path / "poly").exists()
    out = _restyled(root, tmp_path / "camera", "camera")
    assert (out / "test.csv").read_bytes() == (root / "test.csv").read_bytes()


def test_camera_effects_alone_and_all_of_them(source, tmp_path):
    every = restyle.restyle_dataset(source, tmp_path / "every", "camera", workers=1, progress=False,
                                    effects=",".join(reversed(restyle.CAMERA_EFFECTS)))
    assert _files(every) == _files(_restyled(source, tmp_path / "default", "camera"))  # all named = the default
    out = restyle.restyle_dataset(source, tmp_path / "jpeg", "camera", workers=1, progress=False, effects=["jpeg"])
    entry = json.loads((out / "dataset.json").read_text())["restyle"]
    assert entry["effects"] == ["jpeg"]
    for name in SPLITS["test"]:
        draws = entry["sequences"][name]
        assert 40 <= draws["jpeg_quality"] <= 80 and draws["gamma"] == 1.0 and draws["full_well"] == 0.0
        for image in sorted((source / "images" / name).iterdir()):
            original = cv2.imread(str(image), cv2.IMREAD_COLOR)
            ok, data = cv2.imencode(".jpg", original, [cv2.IMWRITE_JPEG_QUALITY, draws["jpeg_quality"]])
            expected = cv2.imdecode(data, cv2.IMREAD_COLOR)  # the JPEG round trip and nothing else
            assert np.array_equal(cv2.imread(str(out / "images" / name / image.name), cv2.IMREAD_COLOR), expected)


def test_unknown_effects_and_effects_of_another_look_are_refused(source, tmp_path):
    from spacepose.config import ConfigError

    with pytest.raises(ConfigError, match=r"--effects sepia: expected one or more of defocus, bloom, .*jpeg"):
        restyle.restyle_dataset(source, tmp_path / "a", "camera", effects="sepia", progress=False)
    with pytest.raises(ConfigError, match="only the camera look"):
        restyle.restyle_dataset(source, tmp_path / "b", "polygons", effects="jpeg", progress=False)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
