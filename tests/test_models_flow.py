"""Flow estimators: DIS accuracy, RAFT sizes, padding and weights, oracle errors."""

from __future__ import annotations

import pytest
import torch
import torchvision.models._api as tv_weights_api

from spacepose.config import FlowConfig
from spacepose.models.flow import (
    DISFlow,
    OracleFlow,
    RAFTFlow,
    _pad_for_raft,
    build_flow_estimator,
)

torch.set_num_threads(1)


def textured(height: int, width: int, seed: int = 0) -> torch.Tensor:
    """A smooth random RGB texture, uint8 (1, 3, H, W)."""
    gen = torch.Generator().manual_seed(seed)
    coarse = torch.rand(1, 3, height // 4, width // 4, generator=gen)
    image = torch.nn.functional.interpolate(coarse, size=(height, width), mode="bicubic", align_corners=False)
    return (image.clamp(0, 1) * 255).round().to(torch.uint8)


@pytest.mark.parametrize("shift", [(3, -2), (-5, 1)])
def test_dis_recovers_integer_shift(shift: tuple[int, int]) -> None:
    dx, dy = shift
    image_t = textured(128, 128)
    image_n = torch.roll(image_t, shifts=(dy, dx), dims=(2, 3))  # content at x in I_t is at x + d in I_n
    flow = DISFlow()(image_t.expand(2, -1, -1, -1), image_n.expand(2, -1, -1, -1))
    assert flow.shape == (2, 2, 128, 128) and flow.dtype == torch.float32
    inner = flow[:, :, 16:-16, 16:-16]
    assert abs(inner[:, 0].median().item() - dx) < 0.25
    assert abs(inner[:, 1].median().item() - dy) < 0.25


def test_dis_float_input_and_bad_preset() -> None:
    image = textured(64, 64)
    a = DISFlow("fast")(image, torch.roll(image, 2, dims=3))
    b = DISFlow("fast")(image.float(), torch.roll(image, 2, dims=3).float())
    torch.testing.assert_close(a, b)
    with pytest.raises(ValueError, match="DIS preset 'slow'"):
        DISFlow("slow")


def test_raft_pads_odd_sizes_and_crops_back() -> None:
    assert tuple(_pad_for_raft(torch.zeros(1, 3, 100, 60)).shape[-2:]) == (128, 128)
    assert tuple(_pad_for_raft(torch.zeros(1, 3, 130, 201)).shape[-2:]) == (136, 208)
    assert tuple(_pad_for_raft(torch.zeros(1, 3, 136, 200)).shape[-2:]) == (136, 200)
    torch.manual_seed(0)
    raft = RAFTFlow("raft_small", num_flow_updates=2)
    images = torch.randint(0, 256, (2, 3, 100, 60), dtype=torch.uint8)
    flow = raft(images, images.flip(0))
    assert flow.shape == (2, 2, 100, 60) and flow.dtype == torch.float32
    assert torch.isfinite(flow).all() and not flow.requires_grad


def test_raft_rejects_bad_inputs_and_stays_frozen() -> None:
    raft = RAFTFlow("raft_small", num_flow_updates=1)
    with pytest.raises(ValueError, match="differ in shape"):
        raft(torch.zeros(1, 3, 64, 64), torch.zeros(1, 3, 64, 72))
    with pytest.raises(ValueError, match=r"image_t must be \(B, 3, H, W\), got \(3, 64, 64\)"):
        raft(torch.zeros(3, 64, 64), torch.zeros(3, 64, 64))
    with pytest.raises(ValueError, match="raft_huge"):
        RAFTFlow("raft_huge")
    raft.train()
    assert not any(m.training for m in raft.modules())
    assert all(not p.requires_grad for p in raft.parameters())


def test_raft_weights_round_trip(tmp_path) -> None:
    torch.manual_seed(1)
    source = RAFTFlow("raft_small", num_flow_updates=2)
    plain, wrapped = tmp_path / "raft_small.pth", tmp_path / "wrapped.pth"
    torch.save(source.raft.state_dict(), plain)
    torch.save({"model": {"module." + k: v for k, v in source.raft.state_dict().items()}}, wrapped)
    images = torch.randint(0, 256, (1, 3, 128, 128), dtype=torch.uint8)
    expected = source(images, images.roll(3, dims=3))
    for path in (plain, wrapped):
        torch.manual_seed(2)  # a different random init, overwritten by the file
        loaded = build_flow_estimator(FlowConfig(model="raft_small", weights=str(path), num_flow_updates=2))
        torch.testing.assert_close(loaded(images, images.roll(3, dims=3)), expected, rtol=0, atol=0)


def test_raft_wrong_files_are_clear_errors(tmp_path) -> None:
    small = tmp_path / "small.pth"
    torch.save(RAFTFlow("raft_small").raft.state_dict(), small)
    with pytest.raises(ValueError, match=rf"{small}.*not a torchvision raft_large state dict"):
        build_flow_estimator(FlowConfig(model="raft_large", weights=str(small)))
    text = tmp_path / "notes.pth"
    text.write_text("not a checkpoint")
    with pytest.raises(ValueError, match=rf"{text}: not a readable torch checkpoint"):
        build_flow_estimator(FlowConfig(model="raft_small", weights=str(text)))
    with pytest.raises(ValueError, match="does not exist"):
        build_flow_estimator(FlowConfig(model="raft_small", weights=str(tmp_path / "missing.pth")))


def test_raft_hub_offline_says_what_to_do(monkeypatch) -> None:
    def offline(*args, **kwargs):
        raise OSError("network unreachable")

    monkeypatch.setattr(tv_weights_api, "load_state_dict_from_url", offline)
    with pytest.raises(ValueError, match=r"download https://download\.pytorch\.org/.*raft_small.*model\.flow\.weights"):
        build_flow_estimator(FlowConfig(model="raft_small", weights="hub"))


def test_oracle_estimator_refuses_to_estimate() -> None:
    with pytest.raises(ValueError, match=r"forward\(images, flow=batch\['flow'\]\)"):
        OracleFlow()(torch.zeros(1, 3, 8, 8), torch.zeros(1, 3, 8, 8))
