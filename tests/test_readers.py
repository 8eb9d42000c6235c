"""Dataset readers and the neutral writer, on small datasets written in each published layout."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from data_fixtures import (
    cube_keypoints,
    small_camera,
    write_csv,
    write_image,
    write_json,
    write_neutral_fixture,
    write_spades_fixture,
    write_spark_fixture,
)

from spacepose.atomic import atomic_write_text
from spacepose.data import detect_format, load_dataset
from spacepose.data.neutral import (
    write_dataset_json,
    write_points_json,
    write_table_csv,
)
from spacepose.data.records import FORMAT_TAG, DataError, Frame
from spacepose.data.spark import official_camera
from spacepose.data.table import (
    frame_number_from_filename,
    read_image_size,
    read_points_json,
    read_table,
)


def all_frames(dataset, split):
    return [f for s in dataset.split(split) for f in s.frames]


def assert_matches_truth(dataset, truth, keypoints=True):
    """Every frame read equals the fixture's ground truth; sequences sorted by frame number."""
    for split, names in truth.splits.items():
        assert [s.name for s in dataset.split(split)] == names
        for seq in dataset.split(split):
            assert [f.index for f in seq.frames] == sorted(f.index for f in seq.frames)
            for f in seq.frames:
                ref = truth.frame(f.sequence, f.filename)
                assert f.image_path == ref.image_path and f.index == ref.index
                assert f.timestamp == pytest.approx(ref.timestamp, abs=1e-9)
                if ref.q is None:
                    assert f.q is None and f.t is None
                    continue
                np.testing.assert_array_equal(f.q, ref.q)
                np.testing.assert_array_equal(f.t, ref.t)
                if keypoints:
                    assert np.abs(f.keypoints_2d - ref.keypoints_2d).max() < 1e-6
                    np.testing.assert_array_equal(f.visibility, ref.visibility)


def rewrite_csv(path: Path, row: int, column: str, value: str) -> None:
    """Set one cell (1-based data row) of a CSV."""
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
        columns = list(rows[0])
    rows[row - 1][column] = value
    write_csv(path, columns, rows)


# --------------------------------------------------------------------------------------------------
# Neutral format


def test_neutral_round_trip_poses_keypoints_boxes_splits(tmp_path):
    truth = write_neutral_fixture(tmp_path, distortion=True)
    dataset = load_dataset(tmp_path, format="neutral")
    assert dataset.source == "synthetic" and dataset.fps == 10.0 and dataset.extras_root is None
    np.testing.assert_array_equal(dataset.camera.K, truth.camera.K)
    np.testing.assert_array_equal(dataset.camera.dist, truth.camera.dist)
    assert (dataset.camera.width, dataset.camera.height) == (64, 48)
    np.testing.assert_array_equal(dataset.keypoints_3d, truth.keypoints_3d)
    assert dataset.keypoint_names == [f"corner{i}" for i in range(8)]
    assert set(dataset.splits) == {"train", "val"}
    assert_matches_truth(dataset, truth)
    for f in all_frames(dataset, "train"):
        np.testing.assert_array_equal(f.bbox, truth.frame(f.sequence, f.filename).bbox)


def test_neutral_without_keypoints_or_boxes_and_unlabelled_split(tmp_path):
    splits = {"train": ["RT000"], "test": ["RT005"]}
    truth = write_neutral_fixture(tmp_path, splits=splits, keypoints=False, bbox=False, unlabelled_splits=("test",))
    header = (tmp_path / "train.csv").read_text().splitlines()[0]
    assert "kp0_u" not in header and "bbox_xmin" not in header
    (tmp_path / "extras").mkdir()
    dataset = load_dataset(tmp_path)
    assert dataset.extras_root == (tmp_path / "extras").resolve()
    assert_matches_truth(dataset, truth, keypoints=False)
    assert all(f.keypoints_2d is None and f.bbox is None for f in all_frames(dataset, "train"))
    assert not dataset.has_labels("test") and dataset.has_labels("train")


def test_neutral_splits_argument_regroups_sequences(tmp_path):
    write_neutral_fixture(tmp_path)
    dataset = load_dataset(tmp_path, splits={"a": ["RT002", "RT000"], "b": ["RT001"]})
    assert {k: [s.name for s in v] for k, v in dataset.splits.items()} == {"a": ["RT002", "RT000"], "b": ["RT001"]}


def test_neutral_split_list_must_match_table(tmp_path):
    write_neutral_fixture(tmp_path)
    (tmp_path / "splits" / "val.txt").write_text("RT002\nRT009\n")
    with pytest.raises(DataError, match=r"val\.txt.*RT009"):
        load_dataset(tmp_path)


def test_write_table_csv_is_atomic_and_exact(tmp_path):
    truth = write_neutral_fixture(tmp_path)
    frames = list(truth.frames.values())
    # Values that need all 17 significant digits survive the text round trip exactly.
    tricky = Frame(frames[0].image_path, "RT000", 0, 0.1 + 0.2, frames[0].q * (1 + 1e-15), frames[0].t / 3,
                   frames[0].keypoints_2d + 1 / 3, frames[0].visibility, frames[0].bbox)
    write_table_csv(tmp_path / "x.csv", [tricky], 8)
    table = read_table(tmp_path / "x.csv")
    assert table.floats("timestamp")[0] == 0.1 + 0.2
    assert table.floats("Tz")[0] == tricky.t[2] and table.floats("Qw")[0] == tricky.q[3]
    assert table.floats("kp3_u")[0] == tricky.keypoints_2d[3, 0]
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


def test_table_rows_with_missing_labels_read_back_as_none(tmp_path):
    truth = write_neutral_fixture(tmp_path, splits={"train": ["RT000"]})
    full, bare, unlabelled = [truth.frame("RT000", f"img00{i}_RT000.png") for i in range(3)]
    bare = Frame(bare.image_path, "RT000", 1, 0.1, bare.q, bare.t)
    unlabelled = Frame(unlabelled.image_path, "RT000", 2, 0.2)
    write_table_csv(tmp_path / "train.csv", [unlabelled, full, bare], 8)
    frames = load_dataset(tmp_path).split("train")[0].frames
    assert [f.index for f in frames] == [0, 1, 2]
    np.testing.assert_array_equal(frames[0].keypoints_2d, full.keypoints_2d)
    np.testing.assert_array_equal(frames[0].bbox, full.bbox)
    assert frames[1].has_pose and frames[1].keypoints_2d is None and frames[1].bbox is None
    assert not frames[2].has_pose and frames[2].keypoints_2d is None


def test_write_table_csv_rejects_non_finite_labels(tmp_path):
    truth = write_neutral_fixture(tmp_path, splits={"train": ["RT000"]})
    f = truth.frame("RT000", "img000_RT000.png")
    kp = f.keypoints_2d.copy()
    kp[2] = np.nan
    bad = Frame(f.image_path, f.sequence, f.index, f.timestamp, f.q, f.t, kp, f.visibility, f.bbox)
    with pytest.raises(ValueError, match="img000_RT000.png: keypoints_2d must be finite"):
        write_table_csv(tmp_path / "x.csv", [bad], 8)
    assert not (tmp_path / "x.csv").exists()


def test_write_text_atomic_keeps_old_file_on_failure(tmp_path):
    path = tmp_path / "a.txt"
    atomic_write_text(path, "old")

    with pytest.raises(TypeError):
        atomic_write_text(path, 123)  # type: ignore[arg-type]  # fails while writing
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_dataset_json_gets_format_facts_and_rejects_contradictions(tmp_path):
    write_dataset_json(tmp_path / "dataset.json", {"source": "synthetic", "fps": 10.0})
    info = json.loads((tmp_path / "dataset.json").read_text())
    assert info["format"] == FORMAT_TAG and info["units"] == "m" and info["quat_order"] == "xyzw"
    assert info["pose_convention"] == "p_cam = R(q) p_body + t"
    with pytest.raises(ValueError, match="quat_order"):
        write_dataset_json(tmp_path / "d2.json", {"quat_order": "wxyz"})


def test_points_json_round_trip_with_mockup_scale_ratio(tmp_path):
    points = cube_keypoints()
    write_points_json(tmp_path / "points.json", points, [f"p{i}" for i in range(8)], mockup_scale_ratio=4.0)
    stored = np.asarray(json.loads((tmp_path / "points.json").read_text())["keypoints"])
    np.testing.assert_allclose(stored, points / 4.0)  # the "multiply" convention: metres = stored * ratio
    read, names = read_points_json(tmp_path / "points.json")
    np.testing.assert_allclose(read, points, rtol=0, atol=1e-15)
    assert names == [f"p{i}" for i in range(8)]


# --------------------------------------------------------------------------------------------------
# SPARK-2024


def test_spark_orders_by_file_number_and_reads_mixed_extensions(tmp_path):
    truth = write_spark_fixture(tmp_path)
    dataset = load_dataset(tmp_path, format="spark")
    assert dataset.source == "spark2024" and list(dataset.splits) == ["train", "val", "test"]
    assert_matches_truth(dataset, truth, keypoints=False)
    train = dataset.split("train")[0]
    assert [f.index for f in train.frames] == [1, 2, 3, 4]
    assert [f.timestamp for f in train.frames] == pytest.approx([0.1, 0.2, 0.3, 0.4])
    assert all(f.image_path.suffix == ".jpg" for f in all_frames(dataset, "val"))
    test = dataset.split("test")
    assert [s.name for s in test] == ["RT001"] and [f.index for f in test[0].frames] == [2, 3, 4, 5]
    assert not dataset.has_labels("test") and dataset.has_labels("train")


def test_spark_default_camera_is_official_and_overridable(tmp_path):
    write_spark_fixture(tmp_path, with_camera=False)
    dataset = load_dataset(tmp_path)
    assert dataset.camera.K[0, 0] == 1745.8644618517126 and dataset.camera.K[1, 1] == 1745.8644618517126
    assert dataset.camera.K[0, 2] == 737.2727957367897 and dataset.camera.K[1, 2] == 528.4719595313072
    assert (dataset.camera.width, dataset.camera.height) == (1440, 1080) and not np.any(dataset.camera.dist)
    other = small_camera(32, 24)
    assert load_dataset(tmp_path, camera=other).camera is other
    np.testing.assert_array_equal(official_camera().K, dataset.camera.K)


def test_spark_needs_points_json(tmp_path):
    write_spark_fixture(tmp_path, with_points=False)
    with pytest.raises(DataError, match="points.json"):
        load_dataset(tmp_path)
    write_json(tmp_path / "elsewhere" / "p.json", {"keypoints": cube_keypoints().tolist()})
    dataset = load_dataset(tmp_path, points=tmp_path / "elsewhere" / "p.json")
    assert dataset.num_keypoints == 8 and dataset.keypoint_names[0] == "kp0"


def test_spark_root_may_be_data_folder_or_split_folder(tmp_path):
    truth = write_spark_fixture(tmp_path)
    points = tmp_path / "points.json"
    from_data = load_dataset(tmp_path / "Data", points=points)
    assert list(from_data.splits) == ["train", "val", "test"]
    assert_matches_truth(from_data, truth, keypoints=False)
    from_split = load_dataset(tmp_path / "Data" / "val", format="spark", points=points)
    assert list(from_split.splits) == ["val"] and [s.name for s in from_split.split("val")] == ["GT002"]


def test_spark_unlabelled_csv(tmp_path):
    write_spark_fixture(tmp_path, with_test=False)
    path = tmp_path / "Data" / "val" / "val.csv"
    with open(path, newline="") as handle:
        rows = [{"filename": r["filename"], "sequence": r["sequence"]} for r in csv.DictReader(handle)]
    write_csv(path, ["filename", "sequence"], rows)
    dataset = load_dataset(tmp_path)
    assert not dataset.has_labels("val") and len(all_frames(dataset, "val")) == 4


# --------------------------------------------------------------------------------------------------
# SPADES-RGB


@pytest.mark.parametrize("labels", ["csv", "json", "json_columns", "h5", "h5_plain"])
def test_spades_label_forms(tmp_path, labels):
    truth = write_spades_fixture(tmp_path, labels=labels)
    dataset = load_dataset(tmp_path, format="spades")
    assert dataset.source == "spades" and list(dataset.splits) == ["all"]
    assert_matches_truth(dataset, truth, keypoints=False)
    suffixes = {f.image_path.suffix for f in dataset.split("all")[1].frames}
    assert suffixes == {".png", ".jpg"}  # RT001 mixes PNG and JPEG


def test_spades_timestamps_from_100us_units(tmp_path):
    write_spades_fixture(tmp_path)
    frames = load_dataset(tmp_path).split("all")[0].frames
    assert [f.timestamp for f in frames] == pytest.approx([0.0, 0.1, 0.2, 0.3])


def test_spades_mockup_scale_ratio_gives_metres(tmp_path):
    truth = write_spades_fixture(tmp_path, mockup_scale_ratio=2.5)
    stored = np.asarray(json.loads((tmp_path / "points.json").read_text())["keypoints"])
    assert np.allclose(stored * 2.5, truth.keypoints_3d)  # the public SPADES code's convention
    dataset = load_dataset(tmp_path)
    assert (dataset.mockup_scale, dataset.mockup_scale_ratio) == ("multiply", 2.5)
    np.testing.assert_allclose(dataset.keypoints_3d, truth.keypoints_3d, atol=1e-15)


@pytest.mark.parametrize("ratio", [0.5, 2.0])
def test_spades_public_convention_reads_back_metres_and_crop_sizes(tmp_path, ratio):
    """points.json written as the public SPADES code reads it (PnP on the file's keypoints, then
    t = tvec * r): the reader gives metres, and the crops built from projected keypoints (SPADES
    has no boxes) have the size of the true keypoint box; the other convention is off by r^2."""
    from spacepose.data.samples import frame_box, frame_keypoints

    truth = write_spades_fixture(tmp_path, mockup_scale_ratio=ratio)
    stored = np.asarray(json.loads((tmp_path / "points.json").read_text())["keypoints"])
    dataset = load_dataset(tmp_path)
    np.testing.assert_allclose(dataset.keypoints_3d, stored * ratio, rtol=0, atol=1e-15)
    np.testing.assert_allclose(dataset.keypoints_3d, truth.keypoints_3d, rtol=0, atol=1e-15)
    other = load_dataset(tmp_path, mockup_scale="divide")
    np.testing.assert_allclose(other.keypoints_3d, truth.keypoints_3d / ratio**2, rtol=1e-12)
    for frame in dataset.split("all")[0].frames:
        assert frame.bbox is None and frame.keypoints_2d is None  # crops come from projected keypoints
        true_box = truth.frame(frame.sequence, frame.filename).bbox
        box = frame_box(frame, frame_keypoints(frame, dataset)[0])
        np.testing.assert_allclose(box, true_box, atol=1e-9)
        wrong = frame_box(frame, frame_keypoints(frame, other)[0])
        side, wrong_side = max(box[2:] - box[:2]), max(wrong[2:] - wrong[:2])
        # About r^-2 times the size (perspective bends it): 4x larger at r = 0.5, 4x smaller at 2.
        assert (wrong_side / side if ratio < 1 else side / wrong_side) > 3.0
    assert dataset.with_mockup_scale("divide").keypoints_3d == pytest.approx(other.keypoints_3d)


def test_coco_keypoints_column_gives_stored_2d_keypoints(tmp_path):
    truth = write_spades_fixture(tmp_path, labels="json", coco_keypoints=True)
    frame = load_dataset(tmp_path).split("all")[2].frames[1]
    np.testing.assert_allclose(frame.keypoints_2d, truth.frame(frame.sequence, frame.filename).keypoints_2d)
    assert frame.visibility.all() and frame.label_row[0].name == "labels.json"
    records = json.loads((tmp_path / "labels.json").read_text())
    records[0]["keypoints"][2] = 0.0  # COCO's "not labelled": no position
    records[1]["keypoints"] = records[1]["keypoints"][:-1]
    (tmp_path / "labels.json").write_text(json.dumps(records))
    with pytest.raises(DataError, match=r"labels.json: row 2, column keypoints: 23 values; expected 3"):
        load_dataset(tmp_path)
    records[1]["keypoints"] += [5.0]
    (tmp_path / "labels.json").write_text(json.dumps(records))
    with pytest.raises(DataError, match=r"row 2, column keypoints: flags must be 0, 1 or 2"):
        load_dataset(tmp_path)
    records[1]["keypoints"][-1] = 1.0
    (tmp_path / "labels.json").write_text(json.dumps(records))
    first = next(f for s in load_dataset(tmp_path).split("all") for f in s.frames if f.filename == records[0]["filename"])
    assert np.isnan(first.keypoints_2d[0]).all() and not first.visibility[0]


def test_spades_split_lists_and_image_root_discovery(tmp_path):
    lists = {"train": ["RT000", "RT002"], "test": ["RT001"]}
    truth = write_spades_fixture(tmp_path, split_lists=lists, image_folder="")
    dataset = load_dataset(tmp_path)
    assert {k: [s.name for s in v] for k, v in dataset.splits.items()} == lists
    assert_matches_truth(dataset, truth, keypoints=False)
    override = load_dataset(tmp_path, splits={"val": ["RT001"]})
    assert list(override.splits) == ["val"]


def test_spades_camera_size_from_first_image(tmp_path):
    write_spades_fixture(tmp_path, with_size=False)
    camera = load_dataset(tmp_path).camera
    assert (camera.width, camera.height) == (64, 48)


def test_spades_without_labels_gives_unlabelled_frames(tmp_path):
    write_spades_fixture(tmp_path, labels="none")
    dataset = load_dataset(tmp_path)
    assert not dataset.has_labels("all") and [len(s) for s in dataset.split("all")] == [4, 4, 4]


# --------------------------------------------------------------------------------------------------
# Format detection


def test_detect_format_of_each_layout(tmp_path):
    write_neutral_fixture(tmp_path / "n")
    write_spark_fixture(tmp_path / "s")
    write_spades_fixture(tmp_path / "a")
    assert detect_format(tmp_path / "n") == "neutral"
    assert detect_format(tmp_path / "s") == "spark"
    assert detect_format(tmp_path / "s" / "Data") == "spark"
    assert detect_format(tmp_path / "a") == "spades"


def test_detect_format_failure_lists_what_was_looked_for(tmp_path):
    (tmp_path / "junk").mkdir()
    with pytest.raises(DataError, match=r"dataset\.json.*Data/.*RT###"):
        detect_format(tmp_path)
    with pytest.raises(DataError, match="valid formats: auto, neutral, spark, spades"):
        load_dataset(tmp_path, format="speed")


# --------------------------------------------------------------------------------------------------
# Bad input -> DataError naming the file (and row)


def test_missing_columns_named_with_those_found(tmp_path):
    write_spades_fixture(tmp_path)
    path = tmp_path / "labels.csv"
    with open(path, newline="") as handle:
        rows = [{k: v for k, v in r.items() if k not in ("Qw", "Tz")} for r in csv.DictReader(handle)]
    write_csv(path, [c for c in rows[0]], rows)
    with pytest.raises(DataError) as info:
        load_dataset(tmp_path)
    message = str(info.value)
    assert str(path) in message and "Tz, Qw" in message and "found: filename, Tx, Ty" in message


@pytest.mark.parametrize(
    ("column", "value", "pattern"),
    [
        ("Tx", "abc", r"row 3, column Tx: 'abc' is not a number"),
        ("Qy", "nan", r"row 3: pose column\(s\) Qy empty or NaN"),
        ("Ty", "", r"row 3, column Ty: empty cell"),
    ],
)
def test_bad_cells_name_file_row_and_column(tmp_path, column, value, pattern):
    write_spades_fixture(tmp_path)
    rewrite_csv(tmp_path / "labels.csv", 3, column, value)
    with pytest.raises(DataError, match=pattern) as info:
        load_dataset(tmp_path)
    assert str(tmp_path / "labels.csv") in str(info.value)


def test_zero_quaternion_names_row(tmp_path):
    write_spark_fixture(tmp_path)
    path = tmp_path / "Data" / "train" / "train.csv"
    for column in ("Qx", "Qy", "Qz", "Qw"):
        rewrite_csv(path, 2, column, "0")
    with pytest.raises(DataError, match=r"train\.csv: row 2: zero quaternion"):
        load_dataset(tmp_path)


def test_duplicate_filename_in_sequence(tmp_path):
    write_spark_fixture(tmp_path)
    path = tmp_path / "Data" / "train" / "train.csv"
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    write_csv(path, list(rows[0]), rows + [rows[1]])
    with pytest.raises(DataError, match=rf"train\.csv: rows 2 and {len(rows) + 1}: duplicate file name"):
        load_dataset(tmp_path)


def test_listed_image_missing_is_named(tmp_path):
    truth = write_neutral_fixture(tmp_path)
    victim = truth.frame("RT001", "img002_RT001.png").image_path
    victim.unlink()
    pattern = r"train\.csv: 1 image file\(s\) listed but missing: row \d+: .*img002_RT001\.png"
    with pytest.raises(DataError, match=pattern):
        load_dataset(tmp_path)


def test_empty_split_and_split_without_frames(tmp_path):
    write_spades_fixture(tmp_path, split_lists={"train": ["RT000"], "val": ["RT007"]})
    with pytest.raises(DataError, match="split 'val' lists sequence RT007, which has no frames"):
        load_dataset(tmp_path)
    (tmp_path / "splits" / "val.txt").write_text("# nothing\n\n")
    with pytest.raises(DataError, match=r"val\.txt: split 'val' lists no sequence"):
        load_dataset(tmp_path)


def test_table_with_header_only_has_no_frames(tmp_path):
    write_neutral_fixture(tmp_path)
    path = tmp_path / "val.csv"
    path.write_text(path.read_text().splitlines()[0] + "\n")
    with pytest.raises(DataError, match=r"val\.csv: split 'val' has no frames"):
        load_dataset(tmp_path)


def test_bad_camera_and_points_files(tmp_path):
    write_spades_fixture(tmp_path)
    write_json(tmp_path / "camera.json", {"cameraMatrix": [[1, 0], [0, 1]], "Nu": 64, "Nv": 48})
    with pytest.raises(DataError, match=r"camera\.json: cameraMatrix must be a finite 3x3"):
        load_dataset(tmp_path)
    write_json(tmp_path / "camera.json", {"cameraMatrix": small_camera().K.tolist(), "Nu": 64, "Nv": 48})
    write_json(tmp_path / "points.json", {"keypoints": [[0, 0]]})
    with pytest.raises(DataError, match=r"points\.json: 'keypoints' must be a non-empty N x 3"):
        load_dataset(tmp_path)


def test_bad_hdf5_labels(tmp_path):
    import h5py

    write_spades_fixture(tmp_path, labels="h5")
    with h5py.File(tmp_path / "h5" / "RT001.h5", "w") as handle:
        handle.create_dataset("other", data=np.zeros(3))
    with pytest.raises(DataError, match=r"RT001\.h5: no dataset /labels/data; found: other"):
        load_dataset(tmp_path)


def test_keypoint_columns_must_match_points_json(tmp_path):
    write_neutral_fixture(tmp_path)
    write_json(tmp_path / "points.json", {"keypoints": cube_keypoints()[:4].tolist()})
    with pytest.raises(DataError, match=r"train\.csv: 8 keypoint column triples but points\.json has 4"):
        load_dataset(tmp_path)


# --------------------------------------------------------------------------------------------------
# Helpers


@pytest.mark.parametrize(
    ("name", "number"),
    [("img002_RT001.jpg", 2), ("img578_RT138.png", 578), ("img0031_GT004.png", 31), ("000123.png", 123),
     ("GT004_frame0031.png", 31), ("cover.png", None)],
)
def test_frame_number_from_filename(name, number):
    assert frame_number_from_filename(name) == number


@pytest.mark.parametrize("suffix", [".png", ".jpg"])
def test_read_image_size_matches_decoder(tmp_path, suffix):
    path = tmp_path / f"a{suffix}"
    write_image(path, width=37, height=21)
    assert read_image_size(path) == (37, 21)
    assert cv2.imread(str(path)).shape[:2] == (21, 37)
    path.write_bytes(path.read_bytes()[:10])
    with pytest.raises(DataError, match=str(path.name)):
        read_image_size(path)


def test_unknown_label_file_type(tmp_path):
    (tmp_path / "labels.txt").write_text("x")
    with pytest.raises(DataError, match=r"labels\.txt: unknown label file type"):
        read_table(tmp_path / "labels.txt")
