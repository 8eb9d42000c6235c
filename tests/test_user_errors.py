"""Every error a user can cause reaches the command line as one line naming the file, key or flag
and what was expected, with exit status 2; a partial weight load is a warning the user sees."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import pytest
import torch

from spacepose.cli import main
from test_evaluate import POINTS, save_tiny_checkpoint, tiny_config, write_dataset


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("errors") / "data", {"train": ["RT000"], "val": ["RT001"],
                                                                       "test": ["RT002"]}, frames=4)


def one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str], *expected: str) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith(f"spacepose {argv[0]}: error: "), err
    for text in expected:
        assert text in err, err
    return err


def train_argv(data: Path, out: Path, *overrides: str) -> list[str]:
    return ["train", "--config", "cpu", "--data", str(data), "--out", str(out), "--no-progress",
            f"num_keypoints={len(POINTS)}", "train.steps=1", "train.warm_start=0", "data.cache=false", *overrides]


def test_a_mistyped_best_metric_fails_when_the_config_is_built(data, tmp_path, capsys) -> None:
    err = one_line_error(capsys, train_argv(data, tmp_path / "run", "train.best_metric=pck11"), "train.best_metric")
    assert "pck10" in err and not (tmp_path / "run").exists()  # before any training, so nothing is lost


def test_an_unknown_validation_split_is_named(data, tmp_path, capsys) -> None:
    one_line_error(capsys, train_argv(data, tmp_path / "run") + ["--val-split", "validation"],
                   "--val-split validation", "has splits test, train, val")


def test_a_missing_weights_file_is_named(data, tmp_path, capsys) -> None:
    one_line_error(capsys, train_argv(data, tmp_path / "run", "model.encoder.weights=/nowhere/vit.safetensors"),
                   "model.encoder.weights: file /nowhere/vit.safetensors does not exist")


def test_offline_hub_weights_say_what_to_do(data, tmp_path, capsys, monkeypatch) -> None:
    from torchvision.models.optical_flow import Raft_Small_Weights

    def offline(*args, **kwargs):
        raise OSError("<urlopen error [Errno -3] Temporary failure in name resolution>")

    monkeypatch.setattr(type(Raft_Small_Weights.DEFAULT), "get_state_dict", offline)
    overrides = ("model.flow.model=raft_small", "model.flow.weights=hub")
    one_line_error(capsys, train_argv(data, tmp_path / "run", *overrides),
                   "model.flow.weights = hub", "set model.flow.weights to the file's path")


def test_an_onnx_file_without_onnxruntime_names_the_extra(data, tmp_path, capsys, monkeypatch) -> None:
    model = tmp_path / "model.onnx"
    model.write_bytes(b"not read: the extra is missing first")
    monkeypatch.setitem(sys.modules, "onnx", None)
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    one_line_error(capsys, ["evaluate", "--checkpoint", str(model), "--data", str(data), "--out", str(tmp_path / "e")],
                   "pip install 'spacepose[export]'")


def test_a_wrong_checkpoint_path_and_a_foreign_override_are_named(data, tmp_path, capsys) -> None:
    one_line_error(capsys, ["evaluate", "--checkpoint", str(tmp_path / "absent.pt"), "--data", str(data),
                            "--out", str(tmp_path / "e")], "absent.pt does not exist")
    checkpoint = save_tiny_checkpoint(tmp_path / "tiny.pt", tiny_config())
    one_line_error(capsys, ["evaluate", "--checkpoint", str(checkpoint), "--data", str(data), "--out",
                            str(tmp_path / "e"), "model.encoder.depth=2"], "only eval.*, infer.*, track.* keys")


def test_a_partial_encoder_load_is_a_warning(tmp_path, caplog) -> None:
    from spacepose.config import EncoderConfig
    from spacepose.models.encoder import build_encoder, load_encoder_weights

    cfg = EncoderConfig(embed_dim=32, depth=1, num_heads=2, patch_size=16, weights=None)
    encoder = build_encoder(cfg, (64, 64), load_weights=False)
    state = {k: v for k, v in encoder.vit.state_dict().items() if not k.startswith("blocks.")}
    path = tmp_path / "partial.pt"
    torch.save(state, path)
    with caplog.at_level(logging.INFO, logger="spacepose.models.encoder"):
        report = load_encoder_weights(build_encoder(cfg, (64, 64), load_weights=False), str(path))
    assert report.missing
    assert [r.levelno for r in caplog.records] == [logging.WARNING]


def test_a_split_is_evaluated_without_the_other_splits_images(data, tmp_path, capsys) -> None:
    import shutil

    copy = tmp_path / "data"
    shutil.copytree(data, copy)
    shutil.rmtree(copy / "images" / "RT000")  # the train split's images are not on this machine
    checkpoint = save_tiny_checkpoint(tmp_path / "tiny.pt", tiny_config())
    assert main(["evaluate", "--checkpoint", str(checkpoint), "--data", str(copy), "--split", "test",
                 "--out", str(tmp_path / "e"), "--overlays", "0", "--no-progress"]) == 0
    one_line_error(capsys, ["evaluate", "--checkpoint", str(checkpoint), "--data", str(copy), "--split", "train",
                            "--out", str(tmp_path / "t")], "train.csv: 4 image file(s) listed but missing")
