"""Training: it learns, resumes exactly, survives a crash mid-checkpoint, stops on NaN, runs under torchrun."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from spacepose.config import Config, ConfigError, load_config, preset_names
from spacepose.data import load_dataset
from spacepose.data.flow_cache import FlowCache, warp_cached_flow
from spacepose.data.samples import TripletDataset
from spacepose.models import build_model, heatmap_loss
from spacepose.models.loading import init_from_checkpoint
from spacepose.synthetic import GeneratorOptions, generate_dataset
from spacepose.train import (
    EpochSampler,
    TrainingError,
    batch_plan,
    lr_factor,
    train,
    validate,
    warm_start_stages,
)
from spacepose.weights.checkpoint import load_checkpoint

TINY = [
    "data.input_size=[32,32]", "data.gap=2", "data.workers=0",
    "model.encoder.patch_size=8", "model.head.num_deconv=1", "model.encoder.embed_dim=32",
    "model.encoder.depth=1", "model.encoder.num_heads=2", "model.fusion.num_heads=2",
    "model.head.deconv_channels=16", "model.head.fusion_channels=8", "model.head.dilations=[1,2]",
    "train.batch_size=4", "train.epochs=3", "train.warmup_steps=2", "train.threads=1",
    "train.log_every=1", "eval.batch_size=8", "train.warm_start=0", "eval.test_rotations=1",
]


def tiny_config(*extra: str) -> Config:
    return load_config("cpu", TINY + list(extra))


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("data") / "synthetic"
    options = GeneratorOptions(sequences=4, frames=10, width=128, height=96, seed=11, splits=(50.0, 25.0, 25.0),
                               workers=1, extras=("flow",), gap=2)
    generate_dataset(out, options, progress=False)
    return out


@pytest.fixture(scope="module")
def tiny_dataset(tiny_data: Path):
    return load_dataset(tiny_data)


def test_lr_schedule_warms_up_then_decays():
    values = [lr_factor(s, 100, 10, 0.01) for s in range(100)]
    assert values[0] == pytest.approx(0.1) and values[9] == pytest.approx(1.0)
    assert all(a >= b for a, b in zip(values[10:], values[11:]))
    assert values[-1] == pytest.approx(0.01, abs=2e-3)


def test_batch_plan_keeps_global_batch():
    cfg = load_config("paper")
    assert batch_plan(cfg, 4) == (32, 1)
    cfg.train.micro_batch = 8
    assert batch_plan(cfg, 4) == (8, 4)
    cfg.train.micro_batch = 48
    with pytest.raises(ConfigError, match="multiple"):
        batch_plan(cfg, 4)


def test_epoch_sampler_shards_and_restarts():
    shards = [EpochSampler(10, seed=3, rank=r, world_size=2) for r in range(2)]
    for s in shards:
        s.set_epoch(1)
    a, b = shards[0].indices(), shards[1].indices()
    assert len(a) == len(b) == 5 and sorted(a + b) == list(range(10))
    shards[0].set_epoch(1, start=2)
    assert list(shards[0]) == a[2:]
    shards[0].set_epoch(2)
    assert shards[0].indices() != a


@pytest.mark.slow
def test_presets_build():
    for name in preset_names():
        cfg = load_config(name, ["model.encoder.weights=null", "model.flow.weights=null"])
        model = build_model(cfg)
        trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
        assert trainable > 0
        if name == "fe":
            assert all(not p.requires_grad for p in model.encoder.parameters())


def test_validation_runs_one_view_whatever_test_rotations_says(tiny_dataset):
    cfg = tiny_config("data.augment.rotation_deg=180", "eval.test_rotations=4", "model.motion_aware=false")
    model = build_model(cfg)
    calls = []
    model.register_forward_hook(lambda module, args, output: calls.append(args[0].shape[0]))
    loader = torch.utils.data.DataLoader(TripletDataset(tiny_dataset, "val", cfg, train=False), batch_size=8)
    metrics = validate(model, loader, cfg, tiny_dataset, "val", torch.device("cpu"), poses=False)
    assert sum(calls) == len(loader.dataset) and "pck10_gt" in metrics
    assert cfg.eval.test_rotations == 4  # the caller's config is left as it was


def test_overfits_a_fixed_batch(tiny_dataset):
    torch.manual_seed(0)
    cfg = tiny_config("train.lr=3e-3", "data.augment.enabled=false")
    samples = TripletDataset(tiny_dataset, "train", cfg, train=False)
    batch = torch.utils.data.default_collate([samples[i] for i in range(4)])
    model = build_model(cfg)
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=cfg.train.lr)
    losses = []
    for _ in range(40):
        loss, _ = heatmap_loss(model(batch["images"]), batch["heatmaps"], batch["weights"], cfg.loss)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.5 * losses[0]


def test_run_folder_contents(tiny_dataset, tmp_path):
    run = tmp_path / "run"
    result = train(tiny_config(), tiny_dataset, run, progress=False)
    assert result.epochs == 3 and result.steps > 0
    for name in ("config.yaml", "last.pt", "best.pt", "model.safetensors", "log.jsonl"):
        assert (run / name).exists(), name
    state = load_checkpoint(run / "last.pt")
    assert state["epoch"] == 3 and "pck10" in state["metrics"]
    assert 0.0 <= state["metrics"]["confidence_median"] < 2.0  # the scale track.confidence_scale reads
    assert any(p.name.startswith("events") for p in (run / "tb").iterdir())


def _next_step_loss(run: Path) -> float:
    import json

    records = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    return [r for r in records if r["kind"] == "step"][-1]["loss"]


def test_resume_gives_the_same_next_step(tiny_dataset, tmp_path):
    cfg = tiny_config()
    steps_per_epoch = len(TripletDataset(tiny_dataset, "train", cfg, train=True)) // cfg.train.batch_size
    stop_at = steps_per_epoch + 1  # mid-epoch, after an epoch boundary
    straight = tmp_path / "straight"
    train(cfg, tiny_dataset, straight, progress=False, max_steps=stop_at + 1)
    resumed = tmp_path / "resumed"
    train(cfg, tiny_dataset, resumed, progress=False, max_steps=stop_at)
    train(cfg, tiny_dataset, resumed, resume=True, progress=False, max_steps=stop_at + 1)
    assert _next_step_loss(resumed) == pytest.approx(_next_step_loss(straight), rel=1e-6)
    a = load_checkpoint(straight / "last.pt")["model"]
    b = load_checkpoint(resumed / "last.pt")["model"]
    assert all(torch.allclose(a[k].float(), b[k].float(), atol=1e-6) for k in a)


def test_crash_during_checkpoint_write_keeps_previous(tiny_dataset, tmp_path, monkeypatch):
    run = tmp_path / "run"
    train(tiny_config("train.epochs=1"), tiny_dataset, run, progress=False)
    before = load_checkpoint(run / "last.pt")

    def broken_save(obj, handle, *args, **kwargs):
        handle.write(b"partial bytes of a checkpoint")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        train(tiny_config("train.epochs=2"), tiny_dataset, run, resume=True, progress=False)
    monkeypatch.undo()
    after = load_checkpoint(run / "last.pt")
    assert after["step"] == before["step"]
    assert not [p for p in run.iterdir() if p.name.endswith(".tmp")]


def test_nan_loss_stops_with_a_clear_message(tiny_dataset, tmp_path, monkeypatch):
    run = tmp_path / "run"
    train(tiny_config("train.epochs=1"), tiny_dataset, run, progress=False)
    good_step = load_checkpoint(run / "last.pt")["step"]

    def nan_loss(outputs, targets, weights, cfg, offsets=(-7, 7)):
        loss = outputs["final"].sum() * float("nan")
        return loss, {"final": loss.detach()}

    monkeypatch.setattr("spacepose.models.heatmap_loss", nan_loss)
    with pytest.raises(TrainingError, match="last good checkpoint"):
        train(tiny_config("train.epochs=2"), tiny_dataset, run, resume=True, progress=False)
    assert load_checkpoint(run / "last.pt")["step"] == good_step


def test_flow_cache_matches_live_flow(tiny_dataset, tmp_path):
    cfg = tiny_config("data.augment.enabled=false", "train.flow_cache=true")
    base = TripletDataset(tiny_dataset, "train", cfg, train=False)
    model = build_model(cfg)
    cache = FlowCache(tmp_path / "cache", len(base), cfg.data.input_size)
    sample = base[0]
    live = model.compute_flow(sample["images"][None])
    cache.store(np.array([0]), live)
    fetched = cache.fetch(torch.tensor([0]))
    assert torch.allclose(fetched, live, atol=0.05)  # float16 storage
    affine = torch.as_tensor(sample["affine"])[None]
    assert torch.allclose(warp_cached_flow(fetched, affine, affine), fetched, atol=1e-4)


def test_warp_cached_flow_follows_the_affine():
    # A uniform flow field seen through a crop scaled by 2 doubles and stays uniform inside.
    h = w = 16
    flow = torch.zeros(1, 2, 2, h, w)
    flow[:, :, 0] = 1.5
    flow[:, :, 1] = -0.5
    base = torch.tensor([[[1.0, 0, 0], [0, 1.0, 0]]], dtype=torch.float64)
    zoom = torch.tensor([[[2.0, 0, -8.0], [0, 2.0, -8.0]]], dtype=torch.float64)
    warped = warp_cached_flow(flow, base, zoom)
    centre = warped[0, :, :, 4:12, 4:12]
    assert torch.allclose(centre[:, 0], torch.full_like(centre[:, 0], 3.0), atol=1e-5)
    assert torch.allclose(centre[:, 1], torch.full_like(centre[:, 1], -1.0), atol=1e-5)


def test_cli_fails_before_work(tmp_path, capsys):
    from spacepose.cli import main

    assert main(["train", "--data", str(tmp_path / "missing"), "--out", str(tmp_path / "run")]) == 2
    assert "does not exist" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("train: {epochs: [}\n")
    assert main(["train", "--config", str(bad), "--data", str(tmp_path), "--out", str(tmp_path / "run")]) == 2
    assert "not valid YAML" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_two_gloo_processes_end_identical(tiny_data, tmp_path):
    run = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "CUDA_VISIBLE_DEVICES": ""}
    command = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "-m", "spacepose",
        "train", "--data", str(tiny_data), "--out", str(run), "--device", "cpu", "--no-progress",
        *TINY, "train.epochs=2", "train.val_every=1", "eval.batch_size=1",
    ]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    check = json.loads((run / "ddp_ranks.json").read_text())
    assert len(check["fingerprints"]) == 2
    assert check["fingerprints"][0] == check["fingerprints"][1] and check["identical"]
    assert (run / "last.pt").exists() and (run / "model.safetensors").exists()
    # Validation every epoch, each rank on its shard, gathered: the metrics of one process validating
    # the final weights on the whole split (batches of one frame on both sides, so that no batching
    # changes a float: PnP on this barely trained model's keypoints amplifies any difference).
    records = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    validations = [r for r in records if r["kind"] == "val"]
    assert len(validations) == 2
    from spacepose.models.loading import load_model

    model, cfg = load_model(run / "last.pt")
    dataset = load_dataset(tiny_data)
    loader = torch.utils.data.DataLoader(TripletDataset(dataset, "val", cfg, train=False), batch_size=1)
    alone = validate(model, loader, cfg, dataset, "val", torch.device("cpu"))
    gathered = validations[-1]
    assert gathered["frames"] == alone["frames"] == sum(len(s.frames) for s in dataset.split("val"))
    for key in ("pck10", "pck5", "e_t", "e_q_deg", "pose_failures"):
        assert gathered[key] == pytest.approx(alone[key], rel=1e-6, nan_ok=True), key


def test_init_from_a_single_frame_run_seeds_the_motion_aware_model(tiny_dataset, tmp_path):
    single = tmp_path / "n-ma"
    train(tiny_config("train.epochs=1", "model.motion_aware=false"), tiny_dataset, single, progress=False)
    source = load_checkpoint(single / "best.pt")["model"]
    run = tmp_path / "ma"
    train(tiny_config("train.epochs=1", "train.lr=0.0", f"train.init_from={single / 'best.pt'}"), tiny_dataset, run,
          progress=False, max_steps=1)
    import json

    report = json.loads((run / "init_from.json").read_text())
    assert "decoders.0.final.weight" in report["loaded"] and "decoders.1.final.weight" in report["loaded"]
    assert any(name.startswith("fusion.") for name in report["missing"])
    model = load_checkpoint(run / "last.pt")["model"]
    for key in ("encoder.vit.pos_embed", "decoders.1.final.weight"):
        original = source[key.replace("decoders.1.", "decoder.")]
        assert torch.equal(model[key], original), key
    with pytest.raises(Exception, match="no tensor"):
        init_from_checkpoint(torch.nn.Linear(3, 2), single / "best.pt")


def test_init_from_a_checkpoint_of_another_crop_size_resamples_its_position_embedding():
    """A 64-px zoo model seeding an 80-px one: its 8 x 8 position embedding becomes the 10 x 10 one
    that the 64-px model itself uses on an 80-px input, every other tensor copied as it is."""
    from spacepose.models.loading import load_model

    source, _ = load_model("zoo:cpu-single-frame")
    cfg = load_config("cpu", ["model.encoder.weights=null", "model.flow.weights=null", "model.motion_aware=false",
                              "data.input_size=[80,80]"])
    model = build_model(cfg)
    report = init_from_checkpoint(model, "zoo:cpu-single-frame")
    assert report["resampled"] == ["encoder.vit.pos_embed"] and not report["missing"] and not report["skipped"]
    assert model.encoder.vit.pos_embed.shape == (1, 100, 96)
    with torch.no_grad():
        assert torch.allclose(model.encoder.vit.pos_embed, source.encoder.position_embedding((10, 10)), atol=1e-6)
    assert torch.equal(model.decoder.final.weight, source.decoder.final.weight)
    same = build_model(load_config("cpu", ["model.encoder.weights=null", "model.flow.weights=null",
                                           "model.motion_aware=false"]))
    assert init_from_checkpoint(same, "zoo:cpu-single-frame")["resampled"] == []
    assert torch.equal(same.encoder.vit.pos_embed, source.encoder.vit.pos_embed)


def test_windows_train_evaluate_and_refuse_checkpoints_of_another_window(tiny_dataset, tmp_path):
    """A causal [-4, -2] model trains from an N-MA start (cached path) and from the live path with
    the flow cache, records its offsets, evaluates; its checkpoint seeds no model of another window."""
    from spacepose.models.loading import load_model
    from spacepose.pipeline.evaluate import evaluate_model
    from spacepose.weights.checkpoint import CheckpointError, config_of

    single = tmp_path / "n-ma"
    train(tiny_config("train.epochs=1", "model.motion_aware=false"), tiny_dataset, single, progress=False)
    causal = tmp_path / "causal"
    train(tiny_config("train.epochs=1", "data.offsets=[-4,-2]", f"train.init_from={single / 'best.pt'}"),
          tiny_dataset, causal, progress=False, max_steps=2)
    assert config_of(load_checkpoint(causal / "last.pt")).data.neighbour_offsets == (-4, -2)
    live = tmp_path / "long"
    train(tiny_config("train.epochs=1", "data.offsets=[-2,-1,1,2]", "data.cache=false", "train.flow_cache=true"),
          tiny_dataset, live, progress=False, max_steps=2)
    model, cfg = load_model(causal / "last.pt")
    result = evaluate_model(model, cfg, tiny_dataset, "test", tmp_path / "eval", overlays=0, progress=False)
    assert result["evaluation"]["offsets"] == [-4, -2] and result["evaluation"]["look_ahead_frames"] == 0
    with pytest.raises(CheckpointError, match=r"data.offsets \[-4, -2\].*data.offsets=\[-4,-2\]"):
        init_from_checkpoint(build_model(tiny_config()), causal / "last.pt")


def test_cached_samples_refuse_what_they_cannot_carry(tiny_dataset, tmp_path):
    with pytest.raises(ConfigError, match="oracle"):
        train(tiny_config("model.flow.model=oracle"), tiny_dataset, tmp_path / "a", progress=False)
    with pytest.raises(ConfigError, match="flow_cache=false"):
        train(tiny_config("train.flow_cache=true"), tiny_dataset, tmp_path / "b", progress=False)
    result = train(tiny_config("data.cache=false", "train.epochs=1"), tiny_dataset, tmp_path / "c", progress=False)
    assert result.steps > 0  # the per-sample loader path still trains


def test_warm_start_splits_the_budget():
    cfg = tiny_config("train.warm_start=0.6", "train.max_minutes=10", "train.lr=2e-3")
    single, motion = warm_start_stages(cfg, Path("w/best.pt"), spent_minutes=6.4)
    assert not single.model.motion_aware and single.train.max_minutes == pytest.approx(6.0)
    assert single.train.warm_start == 0 and single.train.init_from is None
    assert motion.model.motion_aware and motion.train.init_from == str(Path("w/best.pt"))
    assert motion.train.max_minutes == pytest.approx(3.6) and motion.train.lr == pytest.approx(1e-3)
    assert warm_start_stages(cfg, Path("w/best.pt"))[1].train.max_minutes == pytest.approx(4.0)  # after a resume
    with pytest.raises(TrainingError, match="lower train.warm_start"):
        warm_start_stages(cfg, Path("w/best.pt"), spent_minutes=9.9)
    single, motion = warm_start_stages(tiny_config("train.warm_start=0.6", "train.epochs=10"), Path("w/best.pt"))
    assert (single.train.epochs, motion.train.epochs) == (6, 4)
    with pytest.raises(ConfigError, match="warm_start"):
        tiny_config("train.warm_start=1.0")


def test_warm_start_trains_single_frame_then_motion_aware(tiny_data, tiny_dataset, tmp_path):
    from spacepose.cli import main
    from spacepose.config import load_config as load

    run = tmp_path / "run"
    cfg = tiny_config("train.warm_start=0.5", "train.epochs=2", "train.lr=1e-3")
    result = train(cfg, tiny_dataset, run, progress=False)
    warm = load(str(run / "warm-start" / "config.yaml"))
    assert not warm.model.motion_aware and warm.train.epochs == 1
    assert (run / "warm-start" / "model.safetensors").exists()
    final = load(str(run / "config.yaml"))
    assert final.model.motion_aware and final.train.epochs == 1 and final.train.lr == pytest.approx(5e-4)
    assert final.train.init_from == str(run / "warm-start" / "best.pt")
    assert result.steps > 0 and (run / "init_from.json").exists()
    assert any("fusion" in key for key in load_checkpoint(run / "last.pt")["model"])
    # Stopped before the motion-aware stage began: --resume finishes from the finished warm start.
    for name in ("last.pt", "best.pt", "model.safetensors", "init_from.json"):
        (run / name).unlink()
    cfg_file_before = (run / "config.yaml").read_text()
    assert main(["train", "--resume", str(run), "--data", str(tiny_data), "--no-progress"]) == 0
    assert (run / "last.pt").exists() and (run / "init_from.json").exists()
    assert (run / "config.yaml").read_text() == cfg_file_before



def test_resume_needs_only_the_run_folder_and_refuses_other_data(tiny_data, tmp_path, capsys):
    from spacepose.cli import main

    run = tmp_path / "run"
    args = ["train", "--config", "cpu", *TINY, "train.steps=2", "--data", str(tiny_data), "--out", str(run), "--no-progress"]
    assert main(args) == 0
    assert json.loads((run / "data.json").read_text())["data"] == str(tiny_data.resolve())
    assert main(["train", "--resume", str(run), "--no-progress"]) == 0
    assert load_checkpoint(run / "last.pt")["step"] == 2
    assert main(["train", "--resume", str(run), "--data", str(tmp_path), "--no-progress"]) == 2
    assert "another folder" in capsys.readouterr().err


def test_steps_define_the_run_and_its_schedule(tiny_dataset, tmp_path):
    cfg = tiny_config("train.steps=7", "train.epochs=1", "train.warmup_steps=0")
    result = train(cfg, tiny_dataset, tmp_path / "run", progress=False)
    assert result.steps == 7  # more than the one epoch asked for (5 steps here): steps decide
    state = load_checkpoint(tmp_path / "run" / "last.pt")
    assert state["schedule"]["total_steps"] == 7 and state["step"] == 7
    assert state["scheduler"]["_last_lr"][0] == pytest.approx(cfg.train.lr * cfg.train.min_lr_ratio)
    assert state["config"]["model"]["encoder"]["pixel_mean"] == pytest.approx([0.485, 0.456, 0.406])  # resolved, recorded
