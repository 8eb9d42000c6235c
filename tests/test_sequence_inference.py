"""One road for frames in time order: predict and track give the same per-frame poses, the search
budget bounds what an unsure network costs, and saved configs are completed from their preset."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch

from spacepose.cli import main
from spacepose.config import ConfigError, config_from_dict, config_to_dict, load_config, with_inference_overrides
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
