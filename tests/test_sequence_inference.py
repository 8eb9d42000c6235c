"""One road for frames in time order: predict and track give the same per-frame poses, the search
budget bounds what an unsure network costs, and saved configs are completed from their preset."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch

from spacepose.cli import main
from spacepose.config import (
    ConfigError,
    config_from_dict,
    config_to_dict,
    load_config,
    with_inference_overrides,
    with_overrides,
)
from spacepose.data import load_dataset
from spacepose.inference import pose_sequences
from spacepose.models.loading import load_model
from test_evaluate import save_tiny_checkpoint, tiny_config, write_dataset

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def sequences(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("sequences")
    data = write_dataset(root / "data", {"train": ["RT000"], "test": ["RT001", "RT002"]}, frames=6)
    return data, save_tiny_checkpoint(root / "tiny.pt", tiny_config())


def _rows(path: Path) -> dict[str, list[str]]:
    with open(path, newline="") as handle:
        return {row["filename"]: [row[k] for k in ("Tx", "Ty", "Tz", "Qx", "Qy", "Qz", "Qw")]
                for row in csv.DictReader(handle)}


def test_predict_and_track_give_the_same_per_frame_poses(sequences, tmp_path) -> None:
    data, checkpoint = sequences
    footage = ["--images", str(data / "images"), "--camera", str(data / "camera.json"), "--points",
               str(data / "points.json"), "--no-progress"]
    assert main(["predict", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "p")] + footage) == 0
    assert main(["track", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "t")] + footage) == 0
    predicted, tracked = _rows(tmp_path / "p" / "predictions.csv"), _rows(tmp_path / "t" / "frame_poses.csv")
    assert len(predicted) == 3 * 6 and predicted == tracked


def test_the_views_spread_is_recorded_on_request_and_changes_no_pose(sequences) -> None:
    data, checkpoint = sequences
    model, cfg = load_model(checkpoint)
    dataset = load_dataset(data)

    def posed(overrides: list[str]):
        return pose_sequences(model, with_overrides(cfg, overrides), dataset, "test", "cpu", progress=False).predictions

    plain, single = posed([]), posed(["eval.view_spread=true"])
    assert plain.view_spread_deg is None
    np.testing.assert_array_equal(single.poses.q, plain.poses.q)  # the spread is a measurement, not a change
    success = single.poses.success
    assert success.any() and single.view_spread_deg.shape == (len(single),)
    np.testing.assert_allclose(single.view_spread_deg[success], 0.0, atol=1e-3)  # one view is the average
    np.testing.assert_array_equal(single.view_spread_deg[~success], 180.0)

    turns = ["eval.test_rotations=4", "data.augment.rotation_deg=180"]
    four, spread = posed(turns), posed(turns + ["eval.view_spread=true"])
    np.testing.assert_array_equal(spread.poses.q, four.poses.q)
    assert np.all((spread.view_spread_deg >= 0.0) & (spread.view_spread_deg <= 180.0))
    assert spread.view_spread_deg[spread.poses.success].max() > 1e-3  # four views of a random network differ


def test_predict_writes_the_views_spread_when_asked(sequences, tmp_path) -> None:
    data, checkpoint = sequences
    argv = ["predict", "--checkpoint", str(checkpoint), "--images", str(data / "images"), "--camera",
            str(data / "camera.json"), "--points", str(data / "points.json"), "--no-progress"]
    assert main(argv + ["--out", str(tmp_path / "plain")]) == 0
    assert main(argv + ["--out", str(tmp_path / "spread"), "eval.view_spread=true"]) == 0
    with open(tmp_path / "plain" / "keypoints.csv", newline="") as handle:
        assert "view_spread_deg" not in next(csv.reader(handle))
    with open(tmp_path / "spread" / "keypoints.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 3 * 6  # one view (the model's test_rotations): its pose is the average's, or none
    assert all(float(r["view_spread_deg"]) < 1e-3 if r["pose_success"] == "1" else float(r["view_spread_deg"]) == 180.0
               for r in rows)


@pytest.mark.slow
def test_an_unsure_network_searches_once_per_run_of_unplaced_frames(sequences) -> None:
    data, checkpoint = sequences
    model, cfg = load_model(checkpoint)  # random weights: unsure on every frame, no track ever starts
    dataset = load_dataset(data)
    budgeted = pose_sequences(model, cfg, dataset, "test", "cpu", progress=False)
    frames = len(budgeted.predictions)
    assert float(budgeted.predictions.confidence.mean()) < cfg.track.redetect_confidence
    assert budgeted.searched.sum() == 2  # the first frame of each of the two sequences
    every = pose_sequences(model, with_inference_overrides(cfg, ["track.search_every=1"]), dataset, "test", "cpu",
                           progress=False)
    assert every.searched.all()
    searched_frame = every.passes / frames  # a whole-image search and the frame's own pass
    unplaced_frame = 1 + len(cfg.track.rescales) + 1  # the last frame's box, its rescales, a redo
    assert budgeted.passes <= 2 * searched_frame + (frames - 2) * unplaced_frame
    again = pose_sequences(model, with_inference_overrides(cfg, ["track.search_every=3"]), dataset, "test", "cpu",
                           progress=False)
    assert again.searched.sum() == 4  # frames 0 and 3 of each sequence


def test_a_saved_config_lacking_keys_takes_them_from_its_preset() -> None:
    saved = config_to_dict(load_config("cpu"))
    del saved["infer"], saved["track"]["search_every"]
    restored = config_from_dict(saved)
    assert restored.infer.threads == 2 and restored.track.search_every == load_config("cpu").track.search_every
    saved["name"] = "my-own"
    with pytest.raises(ConfigError, match=r"lacks .*infer.* names no preset.*--fill-from"):
        config_from_dict(saved)


def test_upgrade_fills_what_an_older_checkpoint_lacks(tmp_path) -> None:
    cfg = tiny_config()
    checkpoint = save_tiny_checkpoint(tmp_path / "old.pt", cfg)
    state = torch.load(checkpoint, weights_only=True)
    del state["config"]["infer"]
    torch.save(state, checkpoint)
    with pytest.raises(Exception, match="lacks infer"):
        load_model(checkpoint)
    assert main(["upgrade-checkpoint", str(checkpoint), str(tmp_path / "new.pt"), "--fill-from", "defaults"]) == 0
    model, restored = load_model(tmp_path / "new.pt")
    assert restored.infer == type(restored.infer)() and restored.data.input_size == cfg.data.input_size


def test_best_metric_and_choices_are_checked_when_the_config_is_built() -> None:
    from spacepose.config import BEST_METRIC_DIRECTION

    assert BEST_METRIC_DIRECTION["pck10"] == "higher" and BEST_METRIC_DIRECTION["e_q_deg"] == "lower"
    for override, key in (("train.best_metric=pck11", "train.best_metric"), ("infer.autocast=fp8", "infer.autocast"),
                          ("data.edge_policy=wrap", "data.edge_policy"), ("eval.pnp_solver=epnp", "eval.pnp_solver")):
        with pytest.raises(ConfigError, match=key):
            load_config("cpu", [override])


def test_the_cli_constants_match_the_library() -> None:
    from spacepose import metrics
    from spacepose.cli import evaluate, export, restyle, train
    from spacepose.inference.split import CROP_MODES
    from spacepose.models.onnx import MIN_OPSET
    from spacepose.synthetic.restyle import LOOK_SALT
    from spacepose.train.warm_start import WARM_START_DIR

    assert evaluate.CROP_MODES == CROP_MODES and tuple(evaluate.DISTANCE_EDGES) == tuple(metrics.DISTANCE_EDGES)
    assert export.MIN_OPSET == MIN_OPSET and train.WARM_START_DIR == WARM_START_DIR
    assert set(restyle.LOOKS) == set(LOOK_SALT)
    assert np.isfinite(metrics.DISTANCE_EDGES).all()


def test_a_crop_wholly_outside_the_image_is_black_not_an_error(sequences) -> None:
    from spacepose.data.samples import TripletDataset

    data, _ = sequences
    samples = TripletDataset(load_dataset(data), "test", tiny_config(), train=False)
    far = np.array([5000.0, 5000.0, 5100.0, 5100.0])
    assert int(samples.sample(0, box=far)["images"].sum()) == 0
