"""`spacepose track` on a labelled split, an image folder and a video, and its refusals."""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import cv2
import pytest
import torch
from test_evaluate import save_tiny_checkpoint, tiny_config, write_dataset

from spacepose.cli import track as track_cli
from spacepose.data.records import DataError

torch.set_num_threads(1)


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    track_cli.add_arguments(parser)
    return track_cli.run(parser.parse_args(argv))


@pytest.fixture(scope="module")
def tracked_data(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("track")
    data = write_dataset(root / "data", {"train": ["RT000"], "test": ["RT001", "RT002"]}, frames=6)
    return data, save_tiny_checkpoint(root / "tiny.pt", tiny_config())


def test_a_labelled_split_gives_every_output(tracked_data: tuple[Path, Path], tmp_path: Path) -> None:
    data, checkpoint = tracked_data
    assert _run(["--checkpoint", str(checkpoint), "--data", str(data), "--out", str(tmp_path / "out"), "--smooth"]) == 0
    out = tmp_path / "out"
    with open(out / "poses.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 12 and {"wx_deg_s", "vz", "Qw", "Tz", "supported"} <= set(rows[0])
    assert {row["supported"] for row in rows} <= {"0", "1"}
    result = json.loads((out / "metrics.json").read_text())
    assert set(result["comparison"]) == {"per-frame", "tracked (online)", "tracked (smoothed)"}
    assert {"e_q_deg_median", "far_pct", "jitter_deg"} <= set(result["comparison"]["per-frame"])
    assert len(result["lookalikes"]) >= 3 and "look-ahead" in result["window"]
    for name in ("report.md", "frame_poses.csv", "poses_online.csv", "keypoints.csv", "trajectory_RT001.png"):
        assert (out / name).stat().st_size > 0, name
    video = result["overlay_video"]
    if video is not None:  # an OpenCV build without an MP4 encoder writes none, and says so
        capture = cv2.VideoCapture(str(out / video))
        assert capture.isOpened() and int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == 6
        capture.release()


def test_tracker_settings_are_set_on_the_command_line(tracked_data: tuple[Path, Path], tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    from spacepose.config import ConfigError

    data, checkpoint = tracked_data
    common = ["--checkpoint", str(checkpoint), "--data", str(data), "--out", str(tmp_path / "out")]
    assert _run(common + ["track.sure_confidence=0.0", "track.reinit_after=3"]) == 0
    result = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert result["config"]["track"]["sure_confidence"] == 0.0 and result["config"]["track"]["reinit_after"] == 3
    assert result["sure_frames_pct"] == 100.0  # every frame reaches a threshold of 0
    assert "Sure frames" in (tmp_path / "out" / "report.md").read_text()
    assert "note: only" not in capsys.readouterr().out
    assert _run(common + ["track.sure_confidence=1.0"]) == 0  # no frame is that sure: the command says so
    assert "note: only 0 % of frames reach track.sure_confidence 1.0" in capsys.readouterr().out
    with pytest.raises(ConfigError, match=r"only eval.\*, infer.\*, track.\* keys"):
        _run(common + ["model.num_flow_updates=2"])
    with pytest.raises(ConfigError, match="unknown key 'track.sure'"):
        _run(common + ["track.sure=0.5"])
    with pytest.raises(ConfigError, match=r"track.sure_confidence = 1.5; expected a mean keypoint confidence in \[0, 1\]"):
        _run(common + ["track.sure_confidence=1.5"])
    with pytest.raises(ConfigError, match="track.max_coast = 0; expected a number of frames"):
        _run(common + ["track.max_coast=0"])


def test_an_image_folder_and_a_video_are_tracked(tracked_data: tuple[Path, Path], tmp_path: Path) -> None:
    data, checkpoint = tracked_data
    common = ["--checkpoint", str(checkpoint), "--camera", str(data / "camera.json"), "--points", str(data / "points.json")]
    assert _run(common + ["--images", str(data / "images" / "RT001"), "--out", str(tmp_path / "images")]) == 0
    assert len((tmp_path / "images" / "frame_poses.csv").read_text().splitlines()) == 7
    frames = sorted((data / "images" / "RT001").glob("*.png"))
    first = cv2.imread(str(frames[0]))
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, first.shape[1::-1])
    assert writer.isOpened(), "opencv-python-headless writes MJPG (its built-in encoder)"
    for frame in frames:
        writer.write(cv2.imread(str(frame)))
    writer.release()
    assert _run(common + ["--video", str(video), "--out", str(tmp_path / "video")]) == 0
    assert len((tmp_path / "video" / "poses.csv").read_text().splitlines()) == len(frames) + 1


def test_refusals_are_clear(tracked_data: tuple[Path, Path], tmp_path: Path) -> None:
    data, checkpoint = tracked_data
    common = ["--checkpoint", str(checkpoint), "--camera", str(data / "camera.json")]
    broken = tmp_path / "broken.mp4"
    broken.write_bytes(b"not a video")
    with pytest.raises(DataError, match="cannot open it as a video"):
        _run(common + ["--points", str(data / "points.json"), "--video", str(broken), "--out", str(tmp_path / "v")])
    six = tmp_path / "six.json"
    points = json.loads((data / "points.json").read_text())
    six.write_text(json.dumps({k: (v[:6] if isinstance(v, list) else v) for k, v in points.items()}))
    with pytest.raises(DataError, match="predicts 8 keypoints"):
        _run(common + ["--points", str(six), "--images", str(data / "images" / "RT001"), "--out", str(tmp_path / "p")])
    table = (data / "test.csv").read_text().splitlines()
    header = table[0].split(",")
    column = header.index("timestamp")
    rows = [line.split(",") for line in table[1:]]
    rows[1][column], rows[2][column] = rows[2][column], rows[1][column]  # two frames swapped in time
    shuffled = tmp_path / "shuffled"
    import shutil

    shutil.copytree(data, shuffled)
    (shuffled / "test.csv").write_text("\n".join([table[0]] + [",".join(r) for r in rows]) + "\n")
    with pytest.raises(DataError, match="not after the previous frame"):
        _run(["--checkpoint", str(checkpoint), "--data", str(shuffled), "--out", str(tmp_path / "s")])


def test_a_causal_window_model_predicts_and_tracks_with_no_look_ahead(tracked_data: tuple[Path, Path], tmp_path: Path) -> None:
    from spacepose.cli import predict as predict_cli

    data, _ = tracked_data
    cfg = tiny_config()
    cfg.data.offsets = (-2, -1)
    checkpoint = save_tiny_checkpoint(tmp_path / "causal.pt", cfg)
    assert _run(["--checkpoint", str(checkpoint), "--data", str(data), "--out", str(tmp_path / "t")]) == 0
    result = json.loads((tmp_path / "t" / "metrics.json").read_text())
    assert "look-ahead 0 frames" in result["window"] and "t-2, t-1, t" in result["window"]
    parser = argparse.ArgumentParser()
    predict_cli.add_arguments(parser)
    assert predict_cli.run(parser.parse_args(["--checkpoint", str(checkpoint), "--images", str(data / "images"),
                                          "--camera", str(data / "camera.json"), "--points", str(data / "points.json"),
                                          "--out", str(tmp_path / "p")])) == 0
