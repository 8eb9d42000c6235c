"""The model zoo: entries by name, checksums enforced, weights usable wherever weights are accepted."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from spacepose.cli.zoo import list_entries
from spacepose.config import config_to_dict, load_config
from spacepose.models import build_model
from spacepose.models.loading import init_from_checkpoint, load_model
from spacepose.pipeline.zoo import package_weights
from spacepose.weights import zoo
from spacepose.weights.checkpoint import load_checkpoint, save_checkpoint

TINY = ["data.input_size=[32,32]", "model.encoder.patch_size=8", "model.head.num_deconv=1",
        "model.encoder.embed_dim=32", "model.encoder.depth=1", "model.encoder.num_heads=2",
        "model.fusion.num_heads=2", "model.head.deconv_channels=16", "model.head.fusion_channels=8",
        "model.head.dilations=[1,2]", "eval.test_rotations=1"]


@pytest.fixture
def tiny_entry(tmp_path, monkeypatch) -> zoo.ZooEntry:
    """A zoo entry of a tiny single-frame model, in place of the shipped ones."""
    cfg = load_config("cpu", TINY + ["model.motion_aware=false"])
    torch.manual_seed(0)
    model = build_model(cfg)
    save_checkpoint(tmp_path / "tiny.pt", {"model": model.state_dict(), "config": config_to_dict(cfg), "step": 5})
    entry = dataclasses.replace(zoo.CPU_SINGLE_FRAME, name="tiny", filename=str(tmp_path / "tiny.safetensors"))
    sha = package_weights(entry, tmp_path / "tiny.pt", {"pck10_pred": 50.0}, entry.path)
    entry = dataclasses.replace(entry, sha256=sha)
    monkeypatch.setattr(zoo, "ENTRIES", (entry,))
    return entry


def test_an_unknown_name_is_refused_with_the_entries_listed(tiny_entry):
    with pytest.raises(zoo.ZooError, match="zoo:nope: no such entry.*entries: tiny"):
        load_checkpoint("zoo:nope")


def test_a_file_that_fails_its_checksum_is_refused_before_it_is_read(tiny_entry):
    data = bytearray(tiny_entry.path.read_bytes())
    data[-1] ^= 0xFF
    tiny_entry.path.write_bytes(bytes(data))
    with pytest.raises(zoo.ZooError, match=f"{tiny_entry.path} has SHA-256 .*expected {tiny_entry.sha256}"):
        load_checkpoint("zoo:tiny")
    tiny_entry.path.unlink()
    with pytest.raises(zoo.ZooError, match="missing from this installation"):
        load_checkpoint("zoo:tiny")


def test_zoo_weights_load_as_checkpoint_init_and_encoder(tiny_entry):
    state = load_checkpoint("zoo:tiny")
    assert state["zoo"]["name"] == "tiny" and state["zoo"]["step"] == 5
    model, cfg = load_model("zoo:tiny")
    assert not cfg.model.motion_aware
    # The whole model seeds a motion-aware one (both pair decoders from its decoder) ...
    motion = build_model(load_config("cpu", TINY))
    report = init_from_checkpoint(motion, "zoo:tiny")
    assert {"decoders.0.final.weight", "decoders.1.final.weight"} <= set(report["loaded"])
    assert torch.equal(motion.encoder.vit.blocks[0].attn.qkv.weight, model.encoder.vit.blocks[0].attn.qkv.weight)
    # ... and model.encoder.weights=zoo:NAME takes its encoder alone.
    encoder_only = build_model(load_config("cpu", TINY + ["model.encoder.weights=zoo:tiny"]))
    assert torch.equal(encoder_only.encoder.vit.pos_embed, model.encoder.vit.pos_embed)
    assert encoder_only.encoder.load_report.matched


def test_the_shipped_entries_exist_match_their_checksums_and_build():
    for entry in zoo.ENTRIES:
        assert zoo.zoo_weights(entry.name).stat().st_size < 8 * 2**20
        model, cfg = load_model(f"zoo:{entry.name}")
        assert cfg.name == entry.recipe.preset
        assert entry.held_out, "the record's held-out metrics belong in the entry"
        # The file carries the recipe that made it: the entry's, as stated in the code.
        recipe = json.loads(json.dumps(dataclasses.asdict(entry.recipe)))
        shipped = dict(zoo.read_zoo_model(entry.name)["zoo"]["recipe"])
        shipped.setdefault("checkpoint", "best")  # files packaged before the recipes named it
        assert shipped == recipe, entry.name
    assert "zoo:cpu-single-frame" in list_entries()


@pytest.mark.parametrize("shipped", ["best", "last"])
def test_reproduce_runs_a_recipe_end_to_end_and_packages_loadable_weights(tmp_path, monkeypatch, capsys, shipped):
    from spacepose.pipeline.zoo import reproduce

    recipe = zoo.ZooRecipe(
        generate=dict(sequences=4, frames=6, width=128, height=96, seed=5, splits=(2.0, 1.0, 1.0), workers=1),
        preset="cpu", overrides=tuple(TINY + ["model.motion_aware=false", "train.steps=2", "train.batch_size=4",
                                             "data.workers=0", "train.warmup_steps=1"]), steps=2, checkpoint=shipped)
    entry = dataclasses.replace(zoo.CPU_SINGLE_FRAME, name="tiny-recipe", filename=str(tmp_path / "out.safetensors"),
                                recipe=recipe, held_out={})
    metrics = reproduce(entry, tmp_path / "rebuild", progress=False)
    packaged = tmp_path / "rebuild" / "out.safetensors"
    assert packaged.is_file() and set(metrics) >= {"pck10_pred", "e_q_deg"}
    assert f"sha256 {zoo.file_sha256(packaged)}" in capsys.readouterr().out
    monkeypatch.setattr(zoo, "ENTRIES", (dataclasses.replace(entry, filename=str(packaged),
                                                             sha256=zoo.file_sha256(packaged)),))
    state = load_checkpoint("zoo:tiny-recipe")
    assert state["zoo"]["recipe"]["steps"] == 2 and state["zoo"]["held_out"] == metrics
    # The checkpoint the recipe names is the one evaluated and shipped.
    evaluated = json.loads((tmp_path / "rebuild" / "eval" / "metrics.json").read_text())["checkpoint"]
    assert evaluated == str(tmp_path / "rebuild" / "run" / f"{shipped}.pt")
    source = load_checkpoint(tmp_path / "rebuild" / "run" / f"{shipped}.pt")
    assert all(torch.equal(state["model"][k], v) for k, v in source["model"].items())


def test_the_cli_lists_the_zoo(capsys):
    from spacepose.cli import main

    assert main(["zoo", "list"]) == 0
    assert "zoo:cpu-single-frame" in capsys.readouterr().out
    assert main(["zoo", "reproduce", "nope", "--out", "x"]) == 2
    assert "no such entry" in capsys.readouterr().err


def test_training_starts_from_a_zoo_reference(tiny_entry, tmp_path):
    """``train.init_from=zoo:NAME`` is a zoo reference, not a file called "zoo:NAME"."""
    from spacepose.train.distributed import DistributedContext
    from spacepose.train.loop import _build_model

    cfg = load_config("cpu", TINY + ["model.motion_aware=false", "train.init_from=zoo:tiny"])
    model = _build_model(cfg, tmp_path, DistributedContext(0, 0, 1, torch.device("cpu")), resume=False)
    shipped, _ = load_model("zoo:tiny")
    assert torch.equal(model.encoder.vit.pos_embed, shipped.encoder.vit.pos_embed)
    assert (tmp_path / "init_from.json").exists()
