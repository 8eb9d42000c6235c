"""Config: presets resolve with their bases, overrides are typed, unknown keys are errors."""

from pathlib import Path

import pytest

from spacepose.config import ConfigError, config_from_dict, config_to_dict, load_config, preset_names


def test_presets_resolve():
    assert {"cpu", "paper", "n-ma", "fe"} <= set(preset_names())
    paper = load_config("paper")
    assert paper.model.encoder.embed_dim == 768 and paper.model.flow.model == "raft_large"
    assert paper.train.lr == 1.5e-4 and paper.train.batch_size == 128 and paper.train.epochs == 150
    assert paper.data.gap == 7
    nma = load_config("n-ma")
    assert nma.model.motion_aware is False and nma.model.encoder.embed_dim == 768
    fe = load_config("fe")
    assert fe.model.encoder.frozen is True and fe.model.motion_aware is True
    assert load_config("cpu").model.flow.model == "dis"


def test_overrides_are_typed():
    cfg = load_config("cpu", ["train.epochs=3", "data.input_size=[64,96]", "model.encoder.frozen=true", "eval.test_rotations=1"])
    assert cfg.train.epochs == 3 and cfg.data.input_size == (64, 96) and cfg.model.encoder.frozen
    assert cfg.heatmap_size == (16, 24)
    assert load_config("cpu", ["train.lr=3e-4"]).train.lr == 3e-4  # YAML 1.1 reads this as a string
    with pytest.raises(ConfigError, match="expected an integer"):
        load_config("cpu", ["train.epochs=many"])


def test_unknown_key_lists_valid_ones(tmp_path: Path):
    with pytest.raises(ConfigError, match=r"unknown key 'train.epoch'.*train.epochs"):
        load_config("cpu", ["train.epoch=3"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("base: cpu\nmodel:\n  encoder:\n    depht: 2\n")
    with pytest.raises(ConfigError, match=str(bad)):
        load_config(str(bad))


def test_invalid_values_and_files(tmp_path: Path):
    with pytest.raises(ConfigError, match="model.flow.model"):
        load_config("cpu", ["model.flow.model=farneback"])
    with pytest.raises(ConfigError, match="divisible"):
        load_config("cpu", ["data.input_size=[100,128]"])
    with pytest.raises(ConfigError, match="eval.ransac_reprojection_crop"):
        load_config("cpu", ["eval.ransac_reprojection_crop=-0.1"])
    with pytest.raises(ConfigError, match="data.heatmap.occluded_targets"):
        load_config("cpu", ["data.heatmap.occluded_targets=half"])
    with pytest.raises(ConfigError, match="unknown preset"):
        load_config("nonexistent")
    with pytest.raises(ConfigError, match=r"eval.test_rotations = 3; expected 1 \(off\), 2"):
        load_config("cpu", ["eval.test_rotations=3"])
    with pytest.raises(ConfigError, match="eval.test_rotations = 4 needs a square data.input_size"):
        load_config("cpu", ["data.input_size=[64,96]"])
    assert load_config("cpu", ["data.input_size=[64,96]", "eval.test_rotations=2"]).eval.test_rotations == 2
    with pytest.raises(ConfigError, match=r"eval.test_rotations = 2: the model was trained with in-plane rotations up to 0.0"):
        load_config("cpu", ["data.augment.enabled=false", "eval.test_rotations=2"])
    assert load_config("paper").eval.test_rotations == 1  # +-20 deg augmentation: one view
    broken = tmp_path / "broken.yaml"
    broken.write_text("train: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(str(broken))


def test_dict_round_trip():
    cfg = load_config("paper", ["num_keypoints=11"])
    again = config_from_dict(config_to_dict(cfg))
    assert again == cfg


def test_the_paper_preset_is_the_papers_recipe_and_paper_plus_holds_the_improvements():
    paper = load_config("paper")
    assert paper.data.heatmap.decode == "argmax"
    assert (paper.eval.refine, paper.eval.min_confidence, paper.eval.pnp_solver) == (False, 0.0, "iterative")
    assert (paper.eval.ransac_reprojection_px, paper.eval.ransac_reprojection_crop) == (8.0, 0.0)  # OpenCV's
    assert (paper.eval.ransac_iterations, paper.eval.ransac_confidence) == (100, 0.99)
    assert (paper.train.lr, paper.train.batch_size, paper.train.epochs, paper.train.min_lr_ratio) == (1.5e-4, 128, 150, 0.0)
    assert paper.train.weight_decay == 0.0 and paper.model.flow.model == "raft_large"
    augment = paper.data.augment
    assert (augment.scale, augment.rotation_deg, augment.shift) == (0.5, 40.0, 0.16)  # ViTPose's ranges
    assert augment.brightness == augment.contrast == augment.gamma == augment.noise_std == augment.blur_prob == 0.0
    for ablation in ("n-ma", "fe"):
        assert load_config(ablation).eval == paper.eval and load_config(ablation).data == paper.data
    plus = load_config("paper-plus")
    assert plus.data.heatmap.decode == "dark" and plus.eval.pnp_solver == "sqpnp"
    assert not plus.eval.refine and plus.eval.min_confidence == 0.0  # measured: no gain (evaluation.md)
    assert plus.model == paper.model and plus.train.lr == paper.train.lr


def test_spacepose_config_shows_every_value_with_its_source_and_loads_back(tmp_path):
    from spacepose.show_config import describe_config

    text = describe_config("paper", ["train.epochs=3"])
    assert 'decode: "argmax"  # paper.yaml: the paper: keypoints by argmax' in text
    assert "warmup_steps: 500  # paper.yaml: ViTPose" in text
    assert "epochs: 3  # override" in text
    assert 'edge_policy: "clamp"  # default' in text
    path = tmp_path / "resolved.yaml"
    path.write_text(text)
    assert load_config(str(path)) == load_config("paper", ["train.epochs=3"])
