"""Config: presets resolve with their bases, overrides are typed, unknown keys are errors."""

from pathlib import Path

import pytest

from spacepose.config import (
    ConfigError,
    config_from_dict,
    config_to_dict,
    load_config,
    preset_names,
)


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
    assert (augment.scale, augment.rotation_deg, augment.shift) == (0.5, 40.0, 0.0)  # ViTPose's, no centre shift
    assert (augment.jitter_law, augment.rotation_prob) == ("mmpose", 0.6)
    assert augment.brightness == augment.contrast == augment.gamma == augment.noise_std == augment.blur_prob == 0.0
    for ablation in ("n-ma", "fe"):
        assert load_config(ablation).eval == paper.eval and load_config(ablation).data == paper.data
    plus = load_config("paper-plus")
    assert plus.data.heatmap.decode == "dark" and plus.eval.pnp_solver == "sqpnp"
    assert not plus.eval.refine and plus.eval.min_confidence == 0.0  # measured: no gain (evaluation.md)
    assert plus.model == paper.model and plus.train.lr == paper.train.lr


def test_spacepose_config_shows_every_value_with_its_source_and_loads_back(tmp_path):
    from spacepose.cli.config import describe_config

    text = describe_config("paper", ["train.epochs=3"])
    assert 'decode: "argmax"  # paper.yaml: the paper: "we use argmax to extract' in text
    assert "warmup_steps: 500  # paper.yaml: ViTPose" in text
    assert "epochs: 3  # override" in text
    assert "gate_chi2: 22.46  # default" in text
    path = tmp_path / "resolved.yaml"
    path.write_text(text)
    assert load_config(str(path)) == load_config("paper", ["train.epochs=3"])


# What the paper's text states, key by key: every value `spacepose config paper` credits to "the
# paper" must be one of these, and each of these must be credited to it.
PAPER_STATES = {
    "num_keypoints": "the model learns the 2D locations of eight predefined keypoints",
    "data.gap": "the frames are sampled with a seven-frame interval",
    "data.offsets": "three temporally adjacent images I_{t-1}, I_t, I_{t+1} (null: [-gap, gap])",
    "data.heatmap.neighbour_target": "H_{t-1}, H_{t+1} encode the direction and magnitude of each keypoint's motion",
    "data.heatmap.decode": "we use argmax to extract the 2D keypoint locations",
    "model.motion_aware": "the motion-aware model; N-MA (a single image) is an ablation",
    "model.encoder.embed_dim": "a ViT-Base architecture as encoder",
    "model.encoder.depth": "a ViT-Base architecture as encoder",
    "model.encoder.num_heads": "a ViT-Base architecture as encoder",
    "model.encoder.mlp_ratio": "a ViT-Base architecture as encoder",
    "model.encoder.frozen": "the encoder is fine-tuned jointly with the other components",
    "model.flow.model": "a pre-trained RAFT-Large model, kept frozen",
    "model.head.num_deconv": "a decoder D, which consists of a couple of deconvolution blocks",
    "train.epochs": "training runs for 150 epochs",
    "train.batch_size": "a batch size of 128",
    "train.lr": "Adam optimiser with a learning rate of 1.5e-4",
}
# The sources a note of paper.yaml may start with.
SOURCES = ("the paper", "ViTPose", "DCPose", "torchvision", "timm", "OpenCV", "PyTorch", "spacepose's choice")


def printed_sources(text: str) -> dict[str, str]:
    """{dotted key: source comment} of `spacepose config` output (nested by two-space indents)."""
    out, stack = {}, []
    for line in text.splitlines():
        if line.startswith("#"):
            continue
        indent = (len(line) - len(line.lstrip())) // 2
        key, _, rest = line.strip().partition(":")
        del stack[indent:]
        if not rest.strip():
            stack.append(key)
            continue
        out[".".join(stack + [key])] = rest.split("  # ", 1)[1]
    return out


def test_config_paper_credits_the_paper_only_with_what_it_states():
    from spacepose.cli.config import describe_config

    sources = printed_sources(describe_config("paper"))
    credited = {key for key, source in sources.items() if source.startswith("paper.yaml: the paper")}
    assert credited == set(PAPER_STATES)
    for key in ("model.encoder.weights", "model.flow.weights", "model.flow.num_flow_updates"):
        assert not sources[key].startswith("paper.yaml: the paper"), key
    # Every choice that shapes a result is named in the preset with its source; only the tracker's
    # settings (spacepose's own, not part of the paper's pipeline) stay at spacepose's defaults.
    for key, source in sources.items():
        if key.startswith("track."):
            continue
        assert source.startswith("paper.yaml: "), (key, source)
        assert source.removeprefix("paper.yaml: ").startswith(SOURCES), (key, source)


def test_docs_paper_preset_table_lists_every_value_of_the_preset():
    """docs/paper_preset.md's table is the preset: every key it sets, with its value and source."""
    import json

    from spacepose.cli.config import value_sources

    doc = (Path(__file__).parents[1] / "docs" / "paper_preset.md").read_text()
    rows = {}
    for line in doc.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[0].startswith("`") and cells[1].startswith("`"):
            rows[cells[0].strip("`")] = (cells[1].strip("`"), cells[2])
    cfg = config_to_dict(load_config("paper"))
    sources = value_sources("paper", [])
    assert set(rows) == set(sources)
    for key, (value, source) in rows.items():
        node = cfg
        for part in key.split("."):
            node = node[part]
        assert json.loads(value) == node, key
        assert sources[key].removeprefix("paper.yaml: ").startswith(source), key


def test_a_saved_config_naming_no_preset_takes_only_keys_every_preset_agrees_on():
    saved = config_to_dict(load_config("cpu", ["data.augment.scale=0.33"]))
    saved["name"] = "my-own"
    del saved["data"]["augment"]["jpeg_prob"], saved["data"]["augment"]["jpeg_quality_min"]
    restored = config_from_dict(saved)  # off at quality 30 in every preset
    assert restored.data.augment.jpeg_prob == 0.0 and restored.data.augment.jpeg_quality_min == 30
    assert restored.data.augment.scale == 0.33 and restored.name == "my-own"  # the rest is the dict's
    del saved["train"]["lr"]  # presets disagree on it
    with pytest.raises(ConfigError, match=r"lacks .*train\.lr and names no preset"):
        config_from_dict(saved)
