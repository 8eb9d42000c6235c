"""The tracker's sure threshold on a model's own confidence scale (``track.confidence_scale``):
validation records the scale, loading a checkpoint resolves the threshold, an override does too, and a
checkpoint without the scale is refused by name."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from spacepose.config import CPU_CONFIDENCE_MEDIAN, ConfigError, config_to_dict, load_config, with_overrides
from spacepose.inference.options import model_for_inference
from spacepose.inference.predictions import Predictions
from spacepose.models.loading import load_model
from spacepose.models.network import build_model
from spacepose.train.validation import validation_metrics
from spacepose.weights.checkpoint import CheckpointError, save_checkpoint
from test_evaluate import tiny_config

torch.set_num_threads(1)


def _checkpoint(path: Path, overrides: list[str], metrics: dict[str, float] | None) -> Path:
    cfg = with_overrides(tiny_config(), overrides)
    torch.manual_seed(0)
    state = {"model": build_model(cfg).state_dict(), "config": config_to_dict(cfg)}
    if metrics is not None:
        state["metrics"] = metrics
    save_checkpoint(path, state)
    return path


def test_validation_reports_the_median_frame_confidence_of_labelled_frames() -> None:
    frames, n = 4, 3
    confidence = np.array([[0.9, 0.9, 0.9], [0.3, 0.6, np.nan], [0.6, 0.6, 0.6], [0.1, 0.1, 0.1]])
    visibility = np.ones((frames, n), bool)
    visibility[3] = False  # an unlabelled frame does not count
    keypoints = np.zeros((frames, n, 2))
    nan4, nan3 = np.full((frames, 4), np.nan), np.full((frames, 3), np.nan)
    names = np.array([f"f{i}.png" for i in range(frames)])
    predictions = Predictions(np.array(["S"] * frames), names, np.arange(frames), np.zeros(frames, int),
                              np.arange(frames), keypoints, confidence, keypoints.copy(), visibility, nan4, nan3)
    # frame means 0.9, 0.3 (NaN counts 0), 0.6; the unlabelled 0.1 left out: median 0.6
    assert validation_metrics(predictions)["confidence_median"] == pytest.approx(0.6)


def test_loading_resolves_the_threshold_against_the_checkpoint_scale(tmp_path: Path) -> None:
    ratio = 0.5 / CPU_CONFIDENCE_MEDIAN
    scaled = ["track.confidence_scale=validation"]
    path = _checkpoint(tmp_path / "a.pt", scaled, {"pck10": 50.0, "confidence_median": 0.5})
    _, cfg = load_model(path)
    assert cfg.track.confidence_scale == "absolute"
    assert cfg.track.sure_confidence == pytest.approx(0.8 * ratio, abs=1e-4)
    # the crop's re-detection and detection thresholds stay absolute (scaled, they kept lost crops)
    assert (cfg.track.redetect_confidence, cfg.track.detection_confidence) == (0.6, 0.75)
    # a model more confident than the reference: the threshold grows, at most to 1
    sharp = _checkpoint(tmp_path / "c.pt", ["track.confidence_scale=validation", "track.sure_confidence=0.99"],
                        {"confidence_median": 1.0})
    assert load_model(sharp)[1].track.sure_confidence == 1.0
    # asked for at inference, on a checkpoint whose own config states absolute thresholds
    plain = _checkpoint(tmp_path / "b.pt", [], {"confidence_median": 0.5})
    assert load_model(plain)[1].track.sure_confidence == 0.8
    _, cfg, _ = model_for_inference(plain, "cpu", ["track.confidence_scale=validation", "track.sure_confidence=0.9"])
    assert cfg.track.sure_confidence == pytest.approx(0.9 * ratio, abs=1e-4)
    assert cfg.track.confidence_scale == "absolute"
    # an absolute override of a resolved threshold is taken as it is
    _, cfg, _ = model_for_inference(path, "cpu", ["track.sure_confidence=0.3"])
    assert cfg.track.sure_confidence == 0.3


def test_a_checkpoint_without_the_scale_is_refused_by_name(tmp_path: Path) -> None:
    path = _checkpoint(tmp_path / "old.pt", ["track.confidence_scale=validation"], {"pck10": 50.0})
    with pytest.raises(CheckpointError, match=r"old.pt: track.confidence_scale = validation asks for the checkpoint"):
        load_model(path)
    with pytest.raises(CheckpointError, match="zoo:cpu-single-frame: track.confidence_scale = validation"):
        model_for_inference("zoo:cpu-single-frame", "cpu", ["track.confidence_scale=validation"])
    with pytest.raises(ConfigError, match="track.confidence_scale"):
        with_overrides(load_config("cpu"), ["track.confidence_scale=model"])


def test_training_says_when_its_model_would_rarely_be_sure() -> None:
    from spacepose.cli.train import confidence_scale_note

    cfg = load_config("cpu")
    note = confidence_scale_note(cfg, {"pck10": 90.0, "confidence_median": 0.64})
    assert "median validation confidence is 0.64, below track.sure_confidence 0.8" in note
    assert "track.confidence_scale=validation" in note
    assert confidence_scale_note(cfg, {"confidence_median": 0.96}) == ""  # the cpu preset's scale
    assert confidence_scale_note(with_overrides(cfg, ["track.confidence_scale=validation"]),
                                 {"confidence_median": 0.64}) == ""  # already on its own scale
    assert confidence_scale_note(cfg, {}) == ""  # trained without validation
