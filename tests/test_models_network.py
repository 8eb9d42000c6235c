"""The keypoint networks: shapes, frozen parts, pass-through init, gradients, loss, summary."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from spacepose.config import Config, ConfigError, LossConfig, load_config
from spacepose.models import (
    DeformableHeatmapFusion,
    MotionAwareKeypointNet,
    SingleFrameKeypointNet,
    build_model,
    heatmap_loss,
    model_summary,
)

torch.set_num_threads(1)

TINY = [
    "model.encoder.embed_dim=32",
    "model.encoder.depth=1",
    "model.encoder.num_heads=2",
    "model.encoder.drop_path=0.0",
    "model.fusion.num_heads=2",
    "model.head.deconv_channels=16",
    "model.head.fusion_channels=8",
    "model.head.dilations=[1,2]",
    "data.input_size=[64,64]",
    "model.flow.model=oracle",
    # Pinned, so the tests do not follow the cpu preset's tuning: ViT-style p16 patches, 2 deconvs.
    "model.encoder.patch_size=16",
    "model.encoder.conv_stem=false",
    "model.head.num_deconv=2",
    "eval.test_rotations=1",  # the shape tests use non-square inputs
]


def tiny_cfg(*overrides: str) -> Config:
    """The cpu preset shrunk to a 1-block, 32-wide ViT on 64 x 64 crops, oracle flow."""
    return load_config("cpu", TINY + list(overrides))


def random_batch(cfg: Config, batch: int = 2, seed: int = 0) -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    height, width = cfg.data.input_size
    h, w = cfg.heatmap_size
    k = cfg.num_keypoints
    return {
        "images": torch.randint(0, 256, (batch, 3, 3, height, width), dtype=torch.uint8, generator=gen),
        "flow": 4.0 * torch.randn(batch, 2, 2, height, width, generator=gen),
        "heatmaps": torch.rand(batch, 3, k, h, w, generator=gen),
        "weights": torch.ones(batch, 3, k),
    }


def relative_difference(a: torch.Tensor, b: torch.Tensor) -> float:
    return ((a - b).abs().max() / a.abs().max()).item()


@pytest.mark.parametrize("size,keypoints", [((64, 64), 8), ((128, 96), 11), ((96, 64), 8)])
def test_output_shapes(size: tuple[int, int], keypoints: int) -> None:
    cfg = tiny_cfg(f"data.input_size=[{size[0]},{size[1]}]", f"num_keypoints={keypoints}")
    batch = random_batch(cfg)
    expected = (2, keypoints, size[0] // 4, size[1] // 4)
    model = build_model(cfg)
    assert isinstance(model, MotionAwareKeypointNet)
    out = model(batch["images"], flow=batch["flow"])
    assert set(out) == {"final", "motion"}
    assert tuple(out["final"].shape) == expected and out["final"].dtype == torch.float32
    assert tuple(out["motion"].shape) == (2, 2) + expected[1:] and out["motion"].dtype == torch.float32
    single = build_model(dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, motion_aware=False)))
    assert isinstance(single, SingleFrameKeypointNet)
    assert tuple(single(batch["images"])["final"].shape) == expected
    assert tuple(single(batch["images"][:, 1])["final"].shape) == expected


def test_single_frame_uses_only_the_middle_frame() -> None:
    cfg = tiny_cfg("model.motion_aware=false")
    model = build_model(cfg).eval()
    images = random_batch(cfg)["images"]
    other = images.clone()
    other[:, 0] = 0
    other[:, 2] = 255
    with torch.no_grad():
        torch.testing.assert_close(model(images)["final"], model(other)["final"])
        changed = images.clone()
        changed[:, 1] = 255 - changed[:, 1]
        assert relative_difference(model(images)["final"], model(changed)["final"]) > 1e-3


def test_float_images_match_uint8() -> None:
    cfg = tiny_cfg()
    model = build_model(cfg).eval()
    batch = random_batch(cfg)
    with torch.no_grad():
        a = model(batch["images"], flow=batch["flow"])
        b = model(batch["images"].float() / 255.0, flow=batch["flow"])
    for key in a:
        torch.testing.assert_close(a[key], b[key])


def test_bad_inputs_are_clear_errors() -> None:
    cfg = tiny_cfg()
    model = build_model(cfg)
    batch = random_batch(cfg)
    with pytest.raises(ValueError, match=r"expected \(B, 3, 3, H, W\).*got \(2, 3, 64, 64\)"):
        model(batch["images"][:, 1], flow=batch["flow"])
    with pytest.raises(ValueError, match="divisible by the patch size 16"):
        model(torch.zeros(1, 3, 3, 60, 64, dtype=torch.uint8))
    with pytest.raises(ValueError, match=r"flow: expected float \(2, 2, 2, 64, 64\).*got \(2, 2, 64, 64\)"):
        model(batch["images"], flow=batch["flow"][:, 0])
    with pytest.raises(ValueError, match="uint8"):
        model(batch["images"].to(torch.int32), flow=batch["flow"])


def test_oracle_flow_is_required_and_used() -> None:
    cfg = tiny_cfg()
    model = build_model(cfg).eval()
    batch = random_batch(cfg)
    with pytest.raises(ValueError, match="oracle.*flow="):
        model(batch["images"])
    with torch.no_grad():
        a = model(batch["images"], flow=batch["flow"])["motion"][:, 0]
        b = model(batch["images"], flow=-batch["flow"])["motion"][:, 0]
    assert relative_difference(a, b) > 1e-3  # the heads start near zero: compare relatively


def test_flow_model_frozen_and_in_eval_after_train() -> None:
    cfg = tiny_cfg("model.flow.model=raft_small", "model.flow.num_flow_updates=1")
    model = build_model(cfg)
    model.train()
    assert model.encoder.training and model.decoders[0].training
    assert not any(m.training for m in model.flow.modules())
    assert all(not p.requires_grad for p in model.flow.parameters())
    batch = random_batch(cfg, batch=1)
    flow = model.compute_flow(batch["images"])
    assert tuple(flow.shape) == (1, 2, 2, 64, 64) and not flow.requires_grad and torch.isfinite(flow).all()
    out = model(batch["images"])
    heatmap_loss(out, batch["heatmaps"][:1], batch["weights"][:1], cfg.loss)[0].backward()
    assert all(p.grad is None for p in model.flow.parameters())
    assert model.encoder.vit.patch_embed.proj.weight.grad is not None


def test_frozen_encoder_has_no_grad_and_stays_in_eval() -> None:
    cfg = tiny_cfg("model.encoder.frozen=true", "model.encoder.drop_path=0.5")
    model = build_model(cfg).train()
    assert not model.encoder.vit.training
    assert not any(m.training for m in model.encoder.vit.modules())
    assert all(not p.requires_grad for p in model.encoder.parameters())
    batch = random_batch(cfg)
    image = batch["images"][:, 1]
    torch.testing.assert_close(model.encoder(image)[0], model.encoder(image)[0])  # no drop path
    out = model(batch["images"], flow=batch["flow"])
    heatmap_loss(out, batch["heatmaps"], batch["weights"], cfg.loss)[0].backward()
    assert all(p.grad is None for p in model.encoder.parameters())
    assert model.decoders[0].final.weight.grad is not None


def test_unfrozen_encoder_trains_with_drop_path() -> None:
    cfg = tiny_cfg("model.encoder.drop_path=0.5", "model.encoder.depth=2")
    model = build_model(cfg).train()
    image = random_batch(cfg)["images"][:, 1]
    torch.manual_seed(0)
    first = model.encoder(image)[0]
    second = model.encoder(image)[0]
    assert not torch.allclose(first, second)  # stochastic depth active: the encoder is trainable


def test_deformable_fusion_is_exactly_the_average_at_init() -> None:
    torch.manual_seed(0)
    fusion = DeformableHeatmapFusion(num_keypoints=11, channels=16, dilations=(3, 6, 9, 12, 15))
    prev_map, next_map = torch.rand(2, 11, 24, 20), torch.rand(2, 11, 24, 20)
    out = fusion(prev_map, next_map)
    # Up to float32 rounding of grid_sample coordinate normalisation on the CPU path.
    torch.testing.assert_close(out, (prev_map + next_map) / 2, rtol=0, atol=5e-6)
    # And it can learn: the offset and mask predictors and the kernels receive gradient.
    (out * torch.randn_like(out)).sum().backward()
    branch = fusion.branches[0]
    assert branch.offset.weight.grad.abs().sum() > 0
    assert branch.mask.weight.grad.abs().sum() > 0
    assert branch.weight.grad.abs().sum() > 0


def test_shared_fusion_halves_fusion_parameters() -> None:
    separate = build_model(tiny_cfg())
    shared = build_model(tiny_cfg("model.fusion.shared=true"))
    count = lambda m: sum(p.numel() for p in m.fusion.parameters())  # noqa: E731
    assert len(shared.fusion) == 1 and len(separate.fusion) == 2
    assert 2 * count(shared) == count(separate)
    batch = random_batch(tiny_cfg())
    assert tuple(shared(batch["images"], flow=batch["flow"])["motion"].shape) == (2, 2, 8, 16, 16)


def test_gradient_reaches_every_trainable_parameter() -> None:
    """After one SGD step every trainable parameter gets a nonzero gradient.

    One step first: the deformable fusion's offset and mask convolutions start at zero (exact
    pass-through), which by construction blocks the gradient to its trunk until they move.
    """
    torch.manual_seed(0)
    cfg = tiny_cfg()
    model = build_model(cfg).train()
    batch = random_batch(cfg)
    optimizer = torch.optim.SGD(model.parameters(), lr=0.5)
    for _ in range(2):
        optimizer.zero_grad()
        out = model(batch["images"], flow=batch["flow"])
        total, _ = heatmap_loss(out, batch["heatmaps"], batch["weights"], cfg.loss)
        total.backward()
        optimizer.step()
    trainable = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    assert trainable
    dead = [n for n, p in trainable if p.grad is None or not p.grad.abs().sum() > 0]
    assert not dead, f"no gradient for {dead}"


def test_forward_and_loss_under_bf16_autocast() -> None:
    cfg = tiny_cfg()
    model = build_model(cfg)
    batch = random_batch(cfg)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = model(batch["images"], flow=batch["flow"])
        total, _ = heatmap_loss(out, batch["heatmaps"], batch["weights"], cfg.loss)
    assert out["final"].dtype == torch.float32  # the deformable fusion runs in float32
    assert total.dtype == torch.float32 and torch.isfinite(total)
    total.backward()
    assert model.deformable_fusion.branches[0].offset.weight.grad is not None


def test_compute_flow_orders_neighbours() -> None:
    cfg = tiny_cfg("model.flow.model=dis", "data.input_size=[96,96]")
    model = build_model(cfg)
    gen = torch.Generator().manual_seed(3)
    base = torch.nn.functional.interpolate(torch.rand(1, 1, 24, 24, generator=gen), size=(96, 96), mode="bicubic")
    image = (base.clamp(0, 1) * 255).round().to(torch.uint8).expand(1, 3, 96, 96)
    prev_frame = torch.roll(image, shifts=(0, 2), dims=(2, 3))  # content moves +2 px in x
    next_frame = torch.roll(image, shifts=(1, -3), dims=(2, 3))  # +1 in y, -3 in x
    flow = model.compute_flow(torch.stack([prev_frame, image, next_frame], dim=1))
    inner = flow[0, :, :, 16:-16, 16:-16].flatten(2).median(dim=2).values  # (2 neighbours, 2 comps)
    torch.testing.assert_close(inner, torch.tensor([[2.0, 0.0], [-3.0, 1.0]]), atol=0.25, rtol=0)


def test_paper_preset_forward() -> None:
    cfg = load_config(
        "paper", ["model.encoder.weights=null", "model.flow.weights=null", "model.flow.num_flow_updates=2"]
    )
    model = build_model(cfg).eval()
    assert model.flow.variant == "raft_large"
    assert sum(p.numel() for p in model.encoder.parameters()) == 85_843_200  # ViT-B/16 without cls/head
    images = torch.randint(0, 256, (1, 3, 3, 256, 256), dtype=torch.uint8)
    with torch.no_grad():
        out = model(images)
    assert tuple(out["final"].shape) == (1, 8, 64, 64) and tuple(out["motion"].shape) == (1, 2, 8, 64, 64)
    assert all(torch.isfinite(v).all() for v in out.values())


# ------------------------------------------------------------------------------------------------
# Loss


def test_loss_known_answers() -> None:
    cfg = LossConfig(final=1.0, prev=0.5, next=0.25)
    targets = torch.zeros(2, 3, 4, 8, 8)
    weights = torch.ones(2, 3, 4)
    outputs = {"final": targets[:, 1].clone(), "motion": targets[:, [0, 2]].clone()}
    total, terms = heatmap_loss(outputs, targets, weights, cfg)
    assert total.item() == 0.0 and all(v.item() == 0.0 for v in terms.values())
    outputs = {"final": torch.full((2, 4, 8, 8), 2.0), "motion": torch.ones(2, 2, 4, 8, 8)}
    weights[:, 1, :2] = 0.0  # half the joints of t masked out: final term (2^2) halves
    weights[:, 2] = 0.5  # weight 0.5 on every next joint: (0.5 * 1)^2
    total, terms = heatmap_loss(outputs, targets, weights, cfg)
    assert terms["final"].item() == pytest.approx(2.0)
    assert terms["prev"].item() == pytest.approx(1.0)
    assert terms["next"].item() == pytest.approx(0.25)
    assert total.item() == pytest.approx(1.0 * 2.0 + 0.5 * 1.0 + 0.25 * 0.25)
    assert not terms["final"].requires_grad


def test_loss_single_frame_and_autocast() -> None:
    targets = torch.rand(2, 3, 5, 8, 8)
    weights = torch.rand(2, 3, 5)
    pred = torch.rand(2, 5, 8, 8, requires_grad=True)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        low = pred.to(torch.bfloat16)
        total, terms = heatmap_loss({"final": low}, targets, weights, LossConfig())
    assert set(terms) == {"final"} and total.dtype == torch.float32
    expected = ((low.float() - targets[:, 1]) * weights[:, 1, :, None, None]).square().mean()
    torch.testing.assert_close(total, expected)
    total.backward()
    assert pred.grad is not None
    with pytest.raises(ValueError, match=r"the 'final' map is \(2, 5, 4, 4\)"):
        heatmap_loss({"final": torch.zeros(2, 5, 4, 4)}, targets, weights, LossConfig())


# ------------------------------------------------------------------------------------------------
# Summary


def test_summary_counts_parameters_and_flops() -> None:
    cfg = tiny_cfg("model.flow.model=dis", "model.encoder.frozen=true")
    model = build_model(cfg)
    summary = model_summary(model, cfg)
    names = [s.name for s in summary.stages]
    assert names == ["flow", "encoder", "fusion", "decoders", "deformable fusion"]
    assert summary.trainable_params == sum(p.numel() for p in model.parameters() if p.requires_grad)
    stage = {s.name: s for s in summary.stages}
    assert stage["encoder"].trainable_params == 0
    assert stage["encoder"].frozen_params == sum(p.numel() for p in model.encoder.parameters())
    assert stage["flow"].flops is None and "DIS" in stage["flow"].note
    # Deformable fusion on 16 x 16 maps, K = 8, 8 trunk channels, dilations (1, 2): known answer.
    k, c, hw = 8, 8, 16 * 16
    conv = lambda cin, cout: 2 * cin * cout * 9 * hw  # noqa: E731
    deform = 2 * k * 9 * hw + 9 * k * 9 * hw
    expected = conv(3 * k, c) + conv(c, c) + 2 * (conv(c, 2 * k * 9) + conv(c, k * 9) + deform)
    assert stage["deformable fusion"].flops == expected
    assert all(stage[n].flops > 0 for n in ("encoder", "fusion", "decoders"))
    assert "deformable fusion" in str(summary) and summary.as_dict()["flops"] == summary.flops
    assert model.training  # the summary restores the mode


def test_summary_flops_add_up_for_raft_and_single_frame() -> None:
    cfg = tiny_cfg("model.flow.model=raft_small", "model.flow.num_flow_updates=1")
    model = build_model(cfg).eval()
    summary = model_summary(model, cfg, input_size=(64, 96))
    with FlopCounterMode(display=False) as counter, torch.no_grad():
        model.flow(torch.zeros(2, 3, 64, 96), torch.zeros(2, 3, 64, 96))
    flow_stage = summary.stages[0]
    assert flow_stage.flops == counter.get_total_flops() > 0
    assert flow_stage.frozen_params == sum(p.numel() for p in model.flow.parameters())
    single_cfg = tiny_cfg("model.motion_aware=false")
    single = model_summary(build_model(single_cfg), single_cfg)
    assert [s.name for s in single.stages] == ["encoder", "decoders"]


# ------------------------------------------------------------------------------------------------
# Temporal windows


@pytest.mark.parametrize("offsets", [(-14, -7), (-7,), (-14, -7, 7, 14)])
def test_any_window_trains_one_map_per_neighbour(offsets: tuple[int, ...]) -> None:
    """Causal and long windows: one fusion, decoder and motion-aware map per neighbour, the encoder
    on the target's slot, the loss over the final map and every neighbour's map."""
    cfg = tiny_cfg(f"data.offsets={list(offsets)}", "model.flow.model=dis")
    model = build_model(cfg)
    frames = len(offsets) + 1
    assert len(model.decoders) == len(model.fusion) == len(offsets) and model.window[model.target_slot] == 0
    images = torch.randint(0, 256, (2, frames, 3, 64, 64), dtype=torch.uint8)
    flow = model.compute_flow(images)
    assert tuple(flow.shape) == (2, len(offsets), 2, 64, 64)
    out = model(images, flow=flow)
    assert tuple(out["motion"].shape) == (2, len(offsets), 8, 16, 16)
    targets, weights = torch.rand(2, frames, 8, 16, 16), torch.ones(2, frames, 8)
    total, terms = heatmap_loss(out, targets, weights, cfg.loss, offsets)
    expected_names = {"final"} | ({"prev", "next"} if offsets == (-7, 7) else {f"t{o:+d}" for o in offsets})
    assert set(terms) == expected_names
    total.backward()
    assert all(d.final.weight.grad is not None for d in model.decoders)
    # The encoder reads the target slot only: changing every other frame moves no motion token's query.
    single = build_model(dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, motion_aware=False))).eval()
    other = images.clone()
    other[:, [s for s in range(frames) if s != model.target_slot]] = 0
    with torch.no_grad():
        torch.testing.assert_close(single(images)["final"], single(other)["final"])


def test_a_window_of_another_length_is_refused() -> None:
    model = build_model(tiny_cfg("data.offsets=[-14,-7]"))
    with pytest.raises(ValueError, match=r"expected \(B, 3, 3, H, W\)"):
        model(torch.zeros(1, 5, 3, 64, 64, dtype=torch.uint8))
    with pytest.raises(ConfigError, match="increasing"):
        tiny_cfg("data.offsets=[7,-7]")
