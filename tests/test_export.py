"""ONNX export: ORT vs PyTorch parity per preset, dynamic batch, metadata, refusals, atomic writes, CLI."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

ort = pytest.importorskip("onnxruntime")
onnx = pytest.importorskip("onnx")

from spacepose.config import Config, config_to_dict, load_config  # noqa: E402
from spacepose.models import build_model  # noqa: E402
from spacepose.models.loading import load_model
from spacepose.models.onnx import (
    ExportError,
    MissingExportExtra,
    OnnxKeypointNet,
    export_onnx,
    load_onnx_model,
    read_onnx_metadata,
    temporal_window,
)
from spacepose.weights.checkpoint import CheckpointError, save_checkpoint

torch.set_num_threads(1)

TOLERANCE = 1e-4
# The paper's structure (ViT with 16 px patches, two deconvolutions, RAFT, cross-attention fusion,
# five-dilation deformable fusion) at a size that exports in seconds.
SMALL_VIT = [
    "model.encoder.embed_dim=32",
    "model.encoder.depth=1",
    "model.encoder.num_heads=2",
    "model.encoder.weights=null",
    "model.fusion.num_heads=2",
    "model.head.deconv_channels=16",
    "model.head.fusion_channels=8",
    "data.input_size=[64,64]",
]
SMALL_PAPER = SMALL_VIT + ["model.flow.weights=null", "model.flow.num_flow_updates=3"]


def images_batch(cfg: Config, batch: int = 2, seed: int = 1) -> torch.Tensor:
    """Random uint8 windows (B, F, 3, H, W), F = 3 for the paper's t-g, t, t+g."""
    gen = torch.Generator().manual_seed(seed)
    frames = len(temporal_window(cfg)[1])
    return torch.randint(0, 256, (batch, frames, 3, *cfg.data.input_size), dtype=torch.uint8, generator=gen)


def output_names(model: nn.Module, cfg: Config) -> list[str]:
    """The torch network's output names, final first (prev/next, or motion: its own contract)."""
    with torch.no_grad():
        names = list(model(images_batch(cfg, 1)) if cfg.model.flow.model != "oracle" else [])
    return ["final"] + [n for n in names if n != "final"]


def exercised(model: nn.Module, seed: int = 0) -> nn.Module:
    """``model`` in eval mode with every convolution at PyTorch's default init and random BatchNorm
    statistics, so the heads give O(1) maps and the deformable fusion non-zero offsets (the
    project's initialisation gives ~1e-5 maps and zero offsets, which would make parity trivial)."""
    torch.manual_seed(seed)
    for module in model.modules():
        if isinstance(module, (nn.Conv2d, nn.ConvTranspose2d)):
            module.reset_parameters()
        elif isinstance(module, nn.BatchNorm2d):
            module.running_mean.normal_(0.0, 0.1)
            module.running_var.uniform_(0.5, 1.5)
    for name, parameter in model.named_parameters():
        if name.startswith("deformable_fusion.") and name.endswith(".weight") and parameter.dim() == 4:
            parameter.data.add_(0.2 * torch.randn_like(parameter))
    return model.eval()


def max_difference(onnx_maps: dict[str, torch.Tensor], torch_maps: dict[str, torch.Tensor]) -> float:
    return max(float((onnx_maps[k] - torch_maps[k].detach()).abs().max()) for k in onnx_maps)


def assert_parity(net: OnnxKeypointNet, model: nn.Module, images: torch.Tensor, flow: torch.Tensor | None) -> None:
    """ORT and torch agree to TOLERANCE on every exported output, which are far from zero."""
    with torch.no_grad():
        expected = model(images, flow=flow)
    got = net(images, flow=flow)
    assert set(got) == set(net.output_names) and set(got) <= set(expected)
    assert all(got[k].dtype == torch.float32 and got[k].shape == expected[k].shape for k in got)
    assert min(float(expected[k].abs().max()) for k in got) > 1e-2  # a meaningful comparison
    assert max_difference(got, expected) <= TOLERANCE


@pytest.fixture(scope="module")
def cpu_export(tmp_path_factory) -> tuple[nn.Module, Config, Path]:
    """The cpu preset (motion-aware, DIS flow), random weights, exported with its motion maps."""
    cfg = load_config("cpu")
    model = exercised(build_model(cfg, load_weights=False))
    path = tmp_path_factory.mktemp("cpu") / "cpu.onnx"
    export_onnx(model, cfg, path, motion_maps=True)
    return model, cfg, path


def test_cpu_preset_parity_with_dis_flow_as_an_input(cpu_export) -> None:
    model, cfg, path = cpu_export
    assert not any(m.training for m in model.modules())  # the export left the modes as they were
    net, _ = load_onnx_model(path, threads=1)
    assert net.uses_flow and net.flow_input and [i.name for i in net.session.get_inputs()] == ["images", "flow"]
    images = images_batch(cfg)
    flow = model.compute_flow(images)
    assert_parity(net, model, images, flow)
    # Without flow both compute the same DIS flow themselves.
    assert torch.equal(net.compute_flow(images), flow)
    assert_parity(net, model, images, None)


@pytest.mark.parametrize("batch", [1, 3])
def test_the_batch_axis_is_dynamic(cpu_export, batch: int) -> None:
    model, cfg, path = cpu_export  # traced with a batch of 2
    net = OnnxKeypointNet(path, threads=1)
    images = images_batch(cfg, batch, seed=batch)
    assert_parity(net, model, images, model.compute_flow(images))


@pytest.mark.parametrize("offsets", [[-14, -7], [-14, -7, 7, 14]])
def test_other_temporal_windows(tmp_path, offsets: list[int]) -> None:
    """A causal and a long window: F frames in, one flow per neighbour, t at its slot."""
    cfg = load_config("cpu", [f"data.offsets=[{','.join(map(str, offsets))}]"])
    model = exercised(build_model(cfg, load_weights=False))
    metadata = export_onnx(model, cfg, tmp_path / "window.onnx", motion_maps=True)
    window = sorted(offsets + [0])
    assert metadata["offsets"] == offsets and metadata["window"] == window
    assert metadata["target_slot"] == window.index(0)
    assert [i["shape"][1] for i in metadata["inputs"]] == [len(window), len(offsets)]
    net = OnnxKeypointNet(tmp_path / "window.onnx", threads=1)
    images = images_batch(cfg)
    flow = model.compute_flow(images)
    assert torch.equal(net.compute_flow(images), flow)
    assert_parity(net, model, images, flow)


def test_n_ma_parity_and_its_input_forms(tmp_path) -> None:
    cfg = load_config("n-ma", SMALL_VIT)
    model = exercised(build_model(cfg, load_weights=False)).train()  # exported in eval, left training
    path = tmp_path / "n-ma.onnx"
    metadata = export_onnx(model, cfg, path, motion_maps=True)
    assert model.training and all(m.training for m in model.modules())
    assert metadata["inputs"][0]["shape"] == ["batch", 3, 3, 64, 64] and metadata["outputs"] == ["final"]
    assert metadata["window"] == [-7, 0, 7] and metadata["target_slot"] == 1
    model.eval()
    net = OnnxKeypointNet(path, threads=1)
    assert not net.uses_flow and not net.flow_input
    images = images_batch(cfg)
    assert_parity(net, model, images, None)
    assert_parity(net, model, images, 4.0 * torch.randn(2, 2, 2, 64, 64))  # flow ignored, as by torch
    assert_parity(net, model, images[:, metadata["target_slot"]], None)  # a single frame (B, 3, H, W)
    assert_parity(net, model, images.float() / 255.0, None)  # float [0, 1]
    with pytest.raises(ValueError, match=r"expected \(B, 3, 3, 64, 64\)"):
        net(images_batch(load_config("n-ma", SMALL_VIT + ["data.input_size=[32,32]"])))


@pytest.mark.slow
def test_paper_structure_with_raft_large_inside_the_graph(tmp_path) -> None:
    cfg = load_config("paper", SMALL_PAPER + ["model.flow.num_flow_updates=12"])  # the paper's 12
    assert cfg.model.flow.model == "raft_large"
    model = exercised(build_model(cfg, load_weights=False))
    path = tmp_path / "paper.onnx"
    metadata = export_onnx(model, cfg, path, motion_maps=True)
    assert metadata["flow_in_graph"] and not metadata["flow_input"]
    assert metadata["outputs"] == output_names(model, cfg) and len(metadata["outputs"]) > 1
    net = OnnxKeypointNet(path, threads=1)
    assert [i.name for i in net.session.get_inputs()] == ["images"]
    images = images_batch(cfg)
    assert_parity(net, model, images, None)
    with pytest.raises(ValueError, match="inside its graph"):
        net(images, flow=model.compute_flow(images))


def test_paper_structure_with_raft_flow_as_an_input(tmp_path) -> None:
    cfg = load_config("paper", SMALL_PAPER)
    model = exercised(build_model(cfg, load_weights=False))
    path = tmp_path / "paper-flow.onnx"
    export_onnx(model, cfg, path, motion_maps=True, flow_input=True)
    net = OnnxKeypointNet(path, threads=1)
    assert [i.name for i in net.session.get_inputs()] == ["images", "flow"]
    images = images_batch(cfg)
    assert_parity(net, model, images, model.compute_flow(images))
    with pytest.raises(ValueError, match="RAFT weights are not in this file"):
        net(images)


def spacecraft_triplet(size: int = 64, seed: int = 0) -> torch.Tensor:
    """A (1, 3, 3, size, size) uint8 triplet of a drawn spacecraft (a shaded box with two solar
    panels on a dark, starry background) turning by 4 degrees a frame, drawn at 4x and downsampled."""
    import cv2

    rng = np.random.default_rng(seed)
    big = 4 * size
    stars = (rng.random((big, big)) > 0.999) * rng.uniform(80, 255, (big, big))
    frames = []
    for angle in (-4.0, 0.0, 4.0):
        canvas = np.repeat(stars[..., None], 3, axis=2).astype(np.float32) + 6.0
        turn = cv2.getRotationMatrix2D((big / 2, big / 2), 30.0 + angle, 1.0)

        def fill(points: list[tuple[float, float]], colour: tuple[int, int, int]) -> None:
            pts = np.array([[*p, 1.0] for p in points]) * big @ turn.T
            cv2.fillConvexPoly(canvas, np.round(pts).astype(np.int32), colour, lineType=cv2.LINE_AA)

        fill([(0.38, 0.36), (0.62, 0.36), (0.62, 0.64), (0.38, 0.64)], (200, 160, 60))  # body, gold foil
        fill([(0.38, 0.36), (0.62, 0.36), (0.58, 0.30), (0.42, 0.30)], (240, 210, 120))  # lit top face
        fill([(0.08, 0.44), (0.36, 0.44), (0.36, 0.56), (0.08, 0.56)], (40, 60, 150))  # left panel
        fill([(0.64, 0.44), (0.92, 0.44), (0.92, 0.56), (0.64, 0.56)], (40, 60, 150))  # right panel
        small = cv2.resize(np.clip(canvas, 0, 255), (size, size), interpolation=cv2.INTER_AREA)
        frames.append(np.round(small).astype(np.uint8).transpose(2, 0, 1))
    return torch.from_numpy(np.stack(frames))[None]


def test_a_trained_zoo_model_keeps_its_keypoints(tmp_path) -> None:
    model, cfg = load_model("zoo:cpu-single-frame", torch.device("cpu"))  # shipped in the package
    path = tmp_path / "zoo.onnx"
    export_onnx(model, cfg, path)
    net, net_cfg = load_onnx_model(path, threads=1)
    assert net_cfg.num_keypoints == cfg.num_keypoints
    images = torch.cat([spacecraft_triplet(cfg.data.input_size[0], seed) for seed in range(2)])
    with torch.no_grad():
        expected = model(images)["final"]
    got = net(images)["final"]
    assert float((got - expected).abs().max()) <= TOLERANCE
    assert float(expected.amax(dim=(-2, -1)).mean()) > 0.2  # the trained model sees keypoints here
    assert torch.equal(got.flatten(2).argmax(-1), expected.flatten(2).argmax(-1))


def test_metadata_round_trip(cpu_export) -> None:
    model, cfg, path = cpu_export
    net, rebuilt = load_onnx_model(path, threads=1)
    assert (rebuilt.name, rebuilt.num_keypoints, tuple(rebuilt.data.input_size)) == ("cpu", 8, (64, 64))
    assert config_to_dict(rebuilt) == config_to_dict(cfg)
    meta = read_onnx_metadata(path)
    assert meta == net.metadata
    assert meta["heatmap_stride"] == [4, 4] and meta["heatmap_size"] == [16, 16]
    assert meta["offsets"] == [-cfg.data.gap, cfg.data.gap] and meta["gap"] == cfg.data.gap
    assert meta["pixel_mean"] == [0.485, 0.456, 0.406] and meta["pixel_std"] == [0.229, 0.224, 0.225]
    assert meta["flow_model"] == "dis" and meta["flow_input"] and meta["motion_aware"]
    assert meta["window"] == [-7, 0, 7] and meta["frames"] == ["t-7", "t", "t+7"] and meta["target_slot"] == 1
    assert meta["outputs"] == output_names(model, cfg) and meta["preset"] == "cpu"
    assert [i["shape"] for i in meta["inputs"]] == [["batch", 3, 3, 64, 64], ["batch", 2, 2, 64, 64]]
    import spacepose

    assert meta["spacepose_version"] == spacepose.__version__ and meta["format_version"] == 1


def test_files_without_spacepose_metadata_are_refused(tmp_path) -> None:
    from onnx import TensorProto, helper

    graph = helper.make_graph(
        [helper.make_node("Identity", ["x"], ["y"])], "plain",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])],
    )
    plain = tmp_path / "plain.onnx"
    onnx.save(helper.make_model(graph), plain)
    with pytest.raises(CheckpointError, match="has no spacepose metadata; export it with `spacepose export`"):
        load_onnx_model(plain)
    text = tmp_path / "notes.onnx"
    text.write_text("not a model\n")
    with pytest.raises(CheckpointError, match="is not an ONNX model"):
        read_onnx_metadata(text)
    with pytest.raises(CheckpointError, match="does not exist"):
        read_onnx_metadata(tmp_path / "absent.onnx")


class Histogram(nn.Module):
    """A layer with an op that has no ONNX export (aten::histc)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + torch.histc(x, bins=4)[0]


def tiny_single_frame() -> tuple[nn.Module, Config]:
    cfg = load_config("n-ma", SMALL_VIT)
    return build_model(cfg, load_weights=False).eval(), cfg


def test_a_failed_export_names_the_layer_and_leaves_no_file(tmp_path, monkeypatch) -> None:
    model, cfg = tiny_single_frame()
    out = tmp_path / "model.onnx"
    model.decoder.final = Histogram()
    with pytest.raises(ExportError, match=r"layer 'decoder.final' \(Histogram\).*aten::histc"):
        export_onnx(model, cfg, out)
    assert list(tmp_path.iterdir()) == []  # neither the file nor a temporary one
    out.write_bytes(b"previous export")

    def broken(self, tokens, grid):
        raise RuntimeError("cannot trace this")

    model, cfg = tiny_single_frame()
    monkeypatch.setattr(type(model.decoder), "forward", broken)
    with pytest.raises(ExportError, match=r"layer 'decoder' \(HeatmapDecoder\).*cannot trace this"):
        export_onnx(model, cfg, out)
    assert out.read_bytes() == b"previous export" and list(tmp_path.iterdir()) == [out]


def test_impossible_exports_are_refused_clearly(tmp_path) -> None:
    cfg = load_config("cpu")
    model = build_model(cfg, load_weights=False)
    with pytest.raises(ExportError, match=r"'flow' \(DISFlow\).*no torch operation"):
        export_onnx(model, cfg, tmp_path / "a.onnx", flow_input=False)
    with pytest.raises(ExportError, match="GridSample, which needs opset >= 16"):
        export_onnx(model, cfg, tmp_path / "a.onnx", opset=15)
    with pytest.raises(ExportError, match="model.motion_aware = False"):
        export_onnx(model, load_config("cpu", ["model.motion_aware=false"]), tmp_path / "a.onnx")
    assert list(tmp_path.iterdir()) == []


def test_missing_onnx_names_the_extra(tmp_path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "onnx", None)  # makes `import onnx` raise ImportError
    model, cfg = tiny_single_frame()
    with pytest.raises(MissingExportExtra, match=r"pip install 'spacepose\[export\]'"):
        export_onnx(model, cfg, tmp_path / "a.onnx")
    with pytest.raises(ImportError):
        read_onnx_metadata(tmp_path / "a.onnx")


def test_cli_exports_and_checks_parity(tmp_path, capsys) -> None:
    from spacepose.cli import main

    cfg = load_config("cpu", SMALL_VIT)
    model = build_model(cfg, load_weights=False)
    checkpoint = tmp_path / "best.pt"
    save_checkpoint(checkpoint, {"model": model.state_dict(), "config": config_to_dict(cfg)})
    out = tmp_path / "export"
    assert main(["export", "--checkpoint", str(checkpoint), "--out", str(out), "--motion-maps"]) == 0
    printed = capsys.readouterr().out
    assert f"outputs {', '.join(output_names(model, cfg))}" in printed and "max abs difference" in printed
    assert read_onnx_metadata(out / "model.onnx")["inputs"][1]["name"] == "flow"
    assert main(["export", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "b"), "--opset", "13"]) == 2
    assert "opset >= 16" in capsys.readouterr().err and not (tmp_path / "b" / "model.onnx").exists()


@pytest.mark.parametrize("motion_aware", [True, False])
def test_evaluate_predict_and_track_serve_an_onnx_file_with_the_same_results(motion_aware: bool, tmp_path: Path) -> None:
    """`--checkpoint model.onnx` in evaluate, predict and track: the same keypoints and poses as the
    .pt it was exported from (PCK within 0.1 point, E_q within 0.1 deg)."""
    from test_evaluate import save_tiny_checkpoint, tiny_config, write_dataset

    from spacepose.cli import evaluate, predict, track

    data = write_dataset(tmp_path / "data", {"train": ["RT000"], "test": ["RT001"]}, frames=5)
    cfg = tiny_config(motion_aware=motion_aware)
    pt = save_tiny_checkpoint(tmp_path / "tiny.pt", cfg)
    model, cfg = load_model(pt)
    export_onnx(model, cfg, tmp_path / "tiny.onnx")
    results = {}
    for name in ("tiny.pt", "tiny.onnx"):
        parser = argparse.ArgumentParser()
        evaluate.add_arguments(parser)
        evaluate.run(parser.parse_args(["--checkpoint", str(tmp_path / name), "--data", str(data), "--out",
                                        str(tmp_path / f"eval-{name}"), "--overlays", "0"]))
        results[name] = __import__("json").loads((tmp_path / f"eval-{name}" / "metrics.json").read_text())["metrics"]
    for key in ("pck10_pred", "pck5_pred", "e_q_deg", "e_t"):
        a, b = results["tiny.pt"][key], results["tiny.onnx"][key]
        assert (a is None and b is None) or abs(a - b) <= 0.1, key  # None: no pose (random weights)
    import csv

    from spacepose.reports.files import read_predictions_csv

    def keypoints(name: str) -> np.ndarray:
        with open(tmp_path / f"eval-{name}" / "keypoints.csv") as handle:
            rows = list(csv.DictReader(handle))
        return np.array([[float(r[k]) for k in r if k.endswith(("_u", "_v"))] for r in rows])

    np.testing.assert_allclose(keypoints("tiny.onnx"), keypoints("tiny.pt"), atol=1e-3)
    assert read_predictions_csv(tmp_path / "eval-tiny.onnx" / "predictions.csv")["filename"] == \
        read_predictions_csv(tmp_path / "eval-tiny.pt" / "predictions.csv")["filename"]
    for module, extra in ((predict, ["--images", str(data / "images"), "--camera", str(data / "camera.json"),
                                     "--points", str(data / "points.json"), "--out", str(tmp_path / "p")]),
                          (track, ["--data", str(data), "--out", str(tmp_path / "track")])):
        parser = argparse.ArgumentParser()
        module.add_arguments(parser)
        assert module.run(parser.parse_args(["--checkpoint", str(tmp_path / "tiny.onnx")] + extra)) == 0
