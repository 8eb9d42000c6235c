"""`spacepose validate-data` and validate_dataset on clean and broken fixture datasets."""

from __future__ import annotations

import argparse
import csv

import numpy as np
import pytest
from data_fixtures import (
    write_csv,
    write_image,
    write_neutral_fixture,
    write_spades_fixture,
    write_spark_fixture,
)

from spacepose.cli.validate_data import add_arguments, run
from spacepose.data import load_dataset
from spacepose.data.validate import _sample_indices, validate_dataset


def validate_cli(capsys, *argv: str) -> tuple[int, str]:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    status = run(parser.parse_args([str(a) for a in argv]))
    return status, capsys.readouterr().out


def edit_cell(path, sequence, filename, column, value):
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    for row in rows:
        if row["sequence"] == sequence and row["filename"] == filename:
            row[column] = value
    write_csv(path, list(rows[0]), rows)


def test_clean_dataset_exits_0_with_counts(tmp_path, capsys):
    write_neutral_fixture(tmp_path, num_frames=5)
    status, out = validate_cli(capsys, tmp_path)
    assert status == 0, out
    assert "split train: 2 sequences, 10 frames" in out
    assert "split val: 1 sequences, 5 frames" in out
    assert "frames per sequence: min 5, mean 5.0, max 5" in out
    assert "64x48 x10" in out and "no problems found" in out
    assert "projected keypoints inside the image: 100.0 %" in out


def test_summary_numbers(tmp_path):
    truth = write_neutral_fixture(tmp_path, num_frames=6)
    report = validate_dataset(load_dataset(tmp_path), decode_sample=3, header_sample=4)
    assert report.ok and report.problems == []
    train = report.summary["splits"]["train"]
    assert train["sequences"] == 2 and train["frames"] == 12 and train["labelled_frames"] == 12
    assert train["images"] == {"stat": 12, "headers_read": 4, "decoded": 3, "sizes": {"64x48": 4}}
    tz = [f.t[2] for f in truth.frames.values() if f.sequence in ("RT000", "RT001")]
    assert train["tz"] == {"min": min(tz), "max": max(tz)}
    assert train["keypoints_2d"]["frames"] == 12 and train["keypoints_2d"]["max_px"] < 1e-9


def test_corrupt_image_in_sample_is_a_problem(tmp_path, capsys):
    truth = write_neutral_fixture(tmp_path)
    victim = truth.frame("RT002", "img000_RT002.png").image_path
    victim.write_bytes(victim.read_bytes()[:60])  # header intact, pixels truncated
    status, out = validate_cli(capsys, tmp_path, "--decode-all")
    assert status == 1
    assert f"{victim}: cannot be decoded" in out


def test_wrong_image_size_is_a_problem(tmp_path, capsys):
    truth = write_neutral_fixture(tmp_path)
    victim = truth.frame("RT000", "img001_RT000.png").image_path
    write_image(victim, width=32, height=48)
    status, out = validate_cli(capsys, tmp_path)
    assert status == 1
    assert f"{victim}: image is 32x48, camera says 64x48" in out


def test_non_unit_quaternion_is_a_problem(tmp_path, capsys):
    write_neutral_fixture(tmp_path)
    edit_cell(tmp_path / "train.csv", "RT001", "img003_RT001.png", "Qw", "5.0")
    status, out = validate_cli(capsys, tmp_path)
    assert status == 1
    assert "RT001/img003_RT001.png: quaternion norm" in out


def test_keypoints_disagreeing_with_projection_are_a_problem(tmp_path, capsys):
    truth = write_neutral_fixture(tmp_path)
    u = truth.frame("RT002", "img002_RT002.png").keypoints_2d[5, 0]
    edit_cell(tmp_path / "val.csv", "RT002", "img002_RT002.png", "kp5_u", repr(float(u) + 1.5))
    status, out = validate_cli(capsys, tmp_path)
    assert status == 1
    assert "RT002/img002_RT002.png: stored 2D keypoints are up to 1.500 px from the projection" in out
    assert out.count("stored 2D keypoints are up to") == 1


def test_image_size_differing_from_default_spark_camera(tmp_path, capsys):
    write_spark_fixture(tmp_path, with_camera=False)
    status, out = validate_cli(capsys, tmp_path, "--format", "spark")
    assert status == 1
    assert "image is 64x48, camera says 1440x1080" in out
    assert "... and" in out  # 16 frames, at most 10 listed per kind


def test_reader_error_is_one_problem_line(tmp_path, capsys):
    write_neutral_fixture(tmp_path)
    edit_cell(tmp_path / "train.csv", "RT000", "img000_RT000.png", "Tz", "far")
    status, out = validate_cli(capsys, tmp_path)
    assert status == 1
    lines = out.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("problem: ") and "column Tz: 'far' is not a number" in lines[0]


@pytest.mark.parametrize(("n", "k"), [(10, 3), (5, 5), (5, 9), (1000, 50), (4, 0)])
def test_sample_indices_spread_and_bounded(n, k):
    idx = _sample_indices(n, k)
    assert len(idx) == min(n, k) and len(set(idx.tolist())) == len(idx)
    if k:
        assert idx[0] == 0 and idx[-1] == n - 1 and np.all(np.diff(idx) > 0)


# --------------------------------------------------------------------------------------------------
# points.json's mockup_scale convention, decided from the data


def test_keypoint_scale_from_image_bounds_names_the_public_convention(tmp_path, capsys):
    """r = 0.5, written as the public SPADES code reads it: read the other way the keypoints are
    4x too large and leave the image, so the images decide."""
    write_spades_fixture(tmp_path, mockup_scale_ratio=0.5)
    status, out = validate_cli(capsys, tmp_path)
    assert status == 0, out
    assert "keypoint scale: points.json mockup_scale_ratio 0.5, read as keypoints x 0.5 (multiply)" in out
    assert "fits (image bounds): multiply (the one in use)" in out
    scale = validate_dataset(load_dataset(tmp_path)).summary["keypoint_scale"]
    assert scale["fits"] == ["multiply"] and scale["conventions"]["divide"]["inside"] < 0.95
    assert scale["conventions"]["divide"]["box_share"] > 3 * scale["conventions"]["multiply"]["box_share"]

    status, out = validate_cli(capsys, tmp_path, "--mockup-scale", "divide")
    assert status == 1
    assert ("points.json: mockup_scale_ratio 0.5 read with mockup scale 'divide' misfits the data" in out
            and "where 'multiply' fits" in out and "use --mockup-scale multiply" in out)


def test_keypoint_scale_from_stored_2d_keypoints(tmp_path, capsys):
    """r = 2: read the other way the keypoints are 4x too small, still inside the image; stored
    COCO-style 2D keypoints (the hackathon's label form) decide by reprojection error."""
    write_spades_fixture(tmp_path, mockup_scale_ratio=2.0, labels="json", coco_keypoints=True)
    status, out = validate_cli(capsys, tmp_path)
    assert status == 0, out
    assert "multiply: stored 2D keypoints 0.00 px away" in out
    assert "fits (stored 2D keypoints): multiply (the one in use)" in out
    status, out = validate_cli(capsys, tmp_path, "--mockup-scale", "divide")
    assert status == 1 and "read with mockup scale 'divide' misfits the data (stored 2D keypoints" in out


def test_keypoint_scale_undecided_without_2d_keypoints_is_said_not_failed(tmp_path, capsys):
    write_spades_fixture(tmp_path, mockup_scale_ratio=2.0)
    status, out = validate_cli(capsys, tmp_path)
    assert status == 0, out
    assert "fits (image bounds): both; the images alone cannot tell" in out


def test_keypoint_scale_at_ratio_1(tmp_path, capsys):
    write_neutral_fixture(tmp_path)
    status, out = validate_cli(capsys, tmp_path)
    assert status == 0 and "mockup_scale_ratio 1, read as keypoints x 1 (multiply); both conventions agree" in out


# --------------------------------------------------------------------------------------------------
# Timestamps against frame numbers


def test_spades_timestamps_in_seconds_are_named_with_file_sequence_and_row(tmp_path, capsys):
    write_spades_fixture(tmp_path)
    path = tmp_path / "labels.csv"
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    for row in rows:  # seconds where SPADES writes ticks of 100 us
        row["timestamp"] = repr(float(row["timestamp"]) * 1e-4)
    write_csv(path, list(rows[0]), rows)
    status, out = validate_cli(capsys, tmp_path)
    assert status == 1
    row = 1 + next(i for i, r in enumerate(rows) if r["filename"] == "img001_RT000.png")
    assert (f"{path.resolve()}: sequence RT000, row {row} (img001_RT000.png): 0.1 ticks of 100 us (1e-05 s) per frame, "
            "where 10 Hz gives 1000 ticks of 100 us (0.1 s): the column looks like seconds, not ticks of 100 us "
            "(3 of 3 steps off)") in out


def test_one_timestamp_off_is_named(tmp_path, capsys):
    write_neutral_fixture(tmp_path, num_frames=5)
    edit_cell(tmp_path / "train.csv", "RT001", "img003_RT001.png", "timestamp", "0.45")
    status, out = validate_cli(capsys, tmp_path)
    assert status == 1
    with open(tmp_path / "train.csv", newline="") as handle:
        row = 1 + [r["filename"] for r in csv.DictReader(handle)].index("img003_RT001.png")
    assert (f"train.csv: sequence RT001, row {row} (img003_RT001.png): 0.25 s per frame, where 10 Hz gives 0.1 s "
            "(2 of 4 steps off)") in out  # 0.2 -> 0.45 -> 0.4: the steps on both sides of the frame
