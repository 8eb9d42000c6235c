"""The ViT encoder: tokens, and weights from timm, ViTPose, spacepose, .safetensors and .npz files."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import timm
import torch
from safetensors.torch import save_file
from timm.layers import resample_abs_pos_embed
from timm.models.vision_transformer import VisionTransformer

from spacepose.config import EncoderConfig, load_config
from spacepose.models import ViTEncoder, build_encoder, build_model
from spacepose.models.encoder import _checkpoint_grid

torch.set_num_threads(1)

TINY = EncoderConfig(embed_dim=32, depth=1, num_heads=2, patch_size=16, drop_path=0.0)


def images(height: int, width: int, seed: int = 0) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (2, 3, height, width), dtype=torch.uint8, generator=gen)


def encode(encoder: ViTEncoder, x: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return encoder.eval()(x)[0]


def timm_vit(img_size: int | tuple[int, int], class_token: bool = True) -> VisionTransformer:
    """A random timm ViT shaped like TINY, as timm would save it (class token, 1 + N positions)."""
    return VisionTransformer(
        img_size=img_size, patch_size=16, embed_dim=32, depth=1, num_heads=2, num_classes=0,
        class_token=class_token, global_pool="token" if class_token else "",
    )


def test_tokens_and_grid_for_any_divisible_size() -> None:
    encoder = build_encoder(TINY, (64, 48))
    tokens, grid = encoder(images(64, 48))
    assert tuple(tokens.shape) == (2, 12, 32) and grid == (4, 3)
    tokens, grid = encoder(images(96, 64))  # another size: the position embedding is resampled
    assert tuple(tokens.shape) == (2, 24, 32) and grid == (6, 4)
    assert tuple(encoder.position_embedding((6, 4)).shape) == (1, 24, 32)
    with pytest.raises(ValueError, match="divisible by the patch size 16"):
        encoder(images(50, 48))
    with pytest.raises(ValueError, match="divisible by the patch size 16"):
        build_encoder(TINY, (100, 64))


def test_round_trip_through_pth_and_safetensors(tmp_path) -> None:
    torch.manual_seed(0)
    source = build_encoder(TINY, (64, 64))
    pth, st = tmp_path / "vit.pth", tmp_path / "vit.safetensors"
    torch.save({"model": source.vit.state_dict(), "epoch": 3}, pth)
    save_file(source.vit.state_dict(), str(st))
    expected = encode(source, images(64, 64))
    for path in (pth, st):
        torch.manual_seed(1)
        loaded = build_encoder(dataclasses.replace(TINY, weights=str(path)), (64, 64))
        report = loaded.load_report
        assert not report.missing and not report.unexpected and not report.mismatched
        assert len(report.matched) == len(source.vit.state_dict())
        torch.testing.assert_close(encode(loaded, images(64, 64)), expected, rtol=0, atol=0)


def test_loads_encoder_of_a_spacepose_checkpoint(tmp_path) -> None:
    cfg = load_config(
        "cpu",
        ["model.encoder.embed_dim=32", "model.encoder.depth=1", "model.encoder.num_heads=2",
         "model.fusion.num_heads=2", "data.input_size=[64,64]"],
    )
    model = build_model(cfg)
    path = tmp_path / "checkpoint.pt"
    torch.save({"model": model.state_dict(), "step": 10}, path)
    loaded = build_encoder(dataclasses.replace(cfg.model.encoder, weights=str(path)), (64, 64))
    assert not loaded.load_report.missing
    assert any("encoder." in n for n in loaded.load_report.notes)
    torch.testing.assert_close(encode(loaded, images(64, 64)), encode(model.encoder, images(64, 64)))


def test_vitpose_backbone_keys_and_class_slot(tmp_path) -> None:
    """A ViTPose 256x192 checkpoint: backbone. prefix, last_norm, 1 + 16x12 positions, no class token."""
    torch.manual_seed(0)
    vit = timm_vit((256, 192), class_token=False)
    pos = torch.randn(1, 1 + 16 * 12, 32)
    state = {("backbone.last_norm." + k[5:] if k.startswith("norm.") else "backbone." + k): v
             for k, v in vit.state_dict().items()}
    state["backbone.pos_embed"] = pos
    state["keypoint_head.final_layer.weight"] = torch.zeros(17, 256, 1, 1)
    path = tmp_path / "vitpose_b.pth"
    torch.save({"meta": {"epoch": 210}, "state_dict": state}, path)

    same_size = build_encoder(dataclasses.replace(TINY, weights=str(path)), (256, 192))
    torch.testing.assert_close(same_size.vit.pos_embed.data, pos[:, 1:] + pos[:, :1])
    torch.testing.assert_close(same_size.vit.norm.weight.data, vit.norm.weight.data)
    assert "keypoint_head.final_layer.weight" in same_size.load_report.unexpected
    assert not same_size.load_report.missing

    smaller = build_encoder(dataclasses.replace(TINY, weights=str(path)), (128, 128))
    expected = resample_abs_pos_embed(pos[:, 1:] + pos[:, :1], new_size=[8, 8], old_size=[16, 12], num_prefix_tokens=0)
    torch.testing.assert_close(smaller.vit.pos_embed.data, expected)


def test_224_checkpoint_into_256x192(tmp_path) -> None:
    torch.manual_seed(0)
    vit = timm_vit(224)
    path = tmp_path / "vit_224.pth"
    torch.save(vit.state_dict(), path)
    encoder = build_encoder(dataclasses.replace(TINY, weights=str(path)), (256, 192))
    expected = resample_abs_pos_embed(vit.pos_embed.data[:, 1:], new_size=[16, 12], old_size=[14, 14], num_prefix_tokens=0)
    torch.testing.assert_close(encoder.vit.pos_embed.data, expected)
    torch.testing.assert_close(encoder.vit.blocks[0].attn.qkv.weight.data, vit.blocks[0].attn.qkv.weight.data)
    report = encoder.load_report
    assert "cls_token" in report.unexpected and not report.missing
    assert any("14x14 to a 16x12" in n for n in report.notes)
    assert "matched" in str(report)
    assert tuple(encoder(images(256, 192))[0].shape) == (2, 192, 32)


def test_other_patch_size_is_resampled(tmp_path) -> None:
    vit = VisionTransformer(img_size=64, patch_size=8, embed_dim=32, depth=1, num_heads=2, num_classes=0)
    path = tmp_path / "vit_p8.pth"
    torch.save(vit.state_dict(), path)
    encoder = build_encoder(dataclasses.replace(TINY, weights=str(path)), (64, 64))
    assert "patch_embed.proj.weight" in encoder.load_report.matched
    assert any("patch embedding" in n for n in encoder.load_report.notes)


def test_wrong_files_are_clear_errors(tmp_path) -> None:
    text = tmp_path / "readme.pth"
    text.write_text("hello")
    with pytest.raises(ValueError, match=rf"{text}: not a readable torch checkpoint"):
        build_encoder(dataclasses.replace(TINY, weights=str(text)), (64, 64))
    listing = tmp_path / "list.pth"
    torch.save([1, 2, 3], listing)
    with pytest.raises(ValueError, match=rf"{listing}: expected a state dict"):
        build_encoder(dataclasses.replace(TINY, weights=str(listing)), (64, 64))
    unrelated = tmp_path / "resnet.pth"
    torch.save({"conv1.weight": torch.zeros(8, 3, 7, 7), "fc.bias": torch.zeros(10)}, unrelated)
    with pytest.raises(ValueError, match=rf"{unrelated}: no parameter matches the ViT encoder"):
        build_encoder(dataclasses.replace(TINY, weights=str(unrelated)), (64, 64))
    wider = tmp_path / "wider.pth"
    torch.save(VisionTransformer(img_size=64, embed_dim=64, depth=1, num_heads=2, num_classes=0).state_dict(), wider)
    with pytest.raises(ValueError, match="no parameter matches"):
        build_encoder(dataclasses.replace(TINY, weights=str(wider)), (64, 64))
    with pytest.raises(ValueError, match="does not exist"):
        build_encoder(dataclasses.replace(TINY, weights=str(tmp_path / "nothing.pth")), (64, 64))


def test_hub_offline_says_what_to_do(monkeypatch) -> None:
    def offline(*args, **kwargs):
        raise ConnectionError("no network")

    monkeypatch.setattr(timm, "create_model", offline)
    with pytest.raises(ValueError, match=r"hub:vit_tiny.*download.*model\.encoder\.weights"):
        build_encoder(dataclasses.replace(TINY, weights="hub:vit_tiny_patch16_224"), (64, 64))


def test_hub_weights_and_normalisation(monkeypatch) -> None:
    """hub:<name> goes through timm.create_model(pretrained=True); normalisation stays ImageNet's."""
    source = timm_vit(224)
    source.pretrained_cfg = {"mean": (0.5, 0.5, 0.5), "std": (0.5, 0.5, 0.5)}
    calls = []

    def create_model(name, pretrained=False, **kwargs):
        calls.append((name, pretrained))
        return source

    monkeypatch.setattr(timm, "create_model", create_model)
    encoder = build_encoder(dataclasses.replace(TINY, weights="hub:some_vit"), (224, 224))
    assert calls == [("some_vit", True)]
    torch.testing.assert_close(encoder.vit.pos_embed.data, source.pos_embed.data[:, 1:])
    white = torch.full((1, 3, 32, 32), 255, dtype=torch.uint8)
    expected = (1.0 - torch.tensor([0.485, 0.456, 0.406])) / torch.tensor([0.229, 0.224, 0.225])
    torch.testing.assert_close(encoder.normalize(white)[0, :, 0, 0], expected)
    torch.testing.assert_close(encoder.normalize(white.float() / 255), encoder.normalize(white))
    assert "pixel_mean" not in encoder.state_dict()


def test_big_vision_npz(tmp_path) -> None:
    """An AugReg-style .npz (JAX layout) read through timm's loader."""
    rng = np.random.default_rng(0)
    d, heads, hd, mlp = 32, 2, 16, 128

    def arr(*shape):
        return rng.standard_normal(shape).astype(np.float32)

    blk = "Transformer/encoderblock_0/"
    mha = blk + "MultiHeadDotProductAttention_1/"
    arrays = {
        "embedding/kernel": arr(16, 16, 3, d), "embedding/bias": arr(d), "cls": arr(1, 1, d),
        "Transformer/posembed_input/pos_embedding": arr(1, 1 + 4 * 4, d),
        "Transformer/encoder_norm/scale": arr(d), "Transformer/encoder_norm/bias": arr(d),
        blk + "LayerNorm_0/scale": arr(d), blk + "LayerNorm_0/bias": arr(d),
        blk + "LayerNorm_2/scale": arr(d), blk + "LayerNorm_2/bias": arr(d),
        mha + "out/kernel": arr(heads, hd, d), mha + "out/bias": arr(d),
        blk + "MlpBlock_3/Dense_0/kernel": arr(d, mlp), blk + "MlpBlock_3/Dense_0/bias": arr(mlp),
        blk + "MlpBlock_3/Dense_1/kernel": arr(mlp, d), blk + "MlpBlock_3/Dense_1/bias": arr(d),
    }
    for name in ("query", "key", "value"):
        arrays[mha + name + "/kernel"] = arr(d, heads, hd)
        arrays[mha + name + "/bias"] = arr(heads, hd)
    path = tmp_path / "augreg.npz"
    np.savez(path, **arrays)
    encoder = build_encoder(dataclasses.replace(TINY, weights=str(path)), (64, 64))
    vit = encoder.vit
    np.testing.assert_allclose(vit.norm.weight.detach().numpy(), arrays["Transformer/encoder_norm/scale"])
    np.testing.assert_allclose(vit.blocks[0].mlp.fc1.weight.detach().numpy(), arrays[blk + "MlpBlock_3/Dense_0/kernel"].T)
    np.testing.assert_allclose(vit.pos_embed.detach().numpy(), arrays["Transformer/posembed_input/pos_embedding"][:, 1:])
    bad = tmp_path / "other.npz"
    np.savez(bad, weights=arr(3))
    with pytest.raises(ValueError, match=rf"{bad}"):
        build_encoder(dataclasses.replace(TINY, weights=str(bad)), (64, 64))


def test_checkpoint_grid_inference() -> None:
    assert _checkpoint_grid(196, (16, 16)) == (14, 14)
    assert _checkpoint_grid(192, (16, 16)) == (16, 12)  # ViTPose's 256x192 grid for a square model
    assert _checkpoint_grid(192, (12, 16)) == (12, 16)
    assert _checkpoint_grid(48, (8, 6)) == (8, 6)


def test_normalisation_comes_from_the_weights_and_is_used():
    from spacepose.config import EncoderConfig
    from spacepose.models.encoder import resolve_normalization

    augreg = resolve_normalization(EncoderConfig(weights="hub:vit_base_patch16_224.augreg_in21k_ft_in1k"))
    assert augreg.pixel_mean == (0.5, 0.5, 0.5) and augreg.pixel_std == (0.5, 0.5, 0.5)  # timm's config, offline
    assert resolve_normalization(EncoderConfig()).pixel_mean == (0.485, 0.456, 0.406)  # ImageNet by default
    explicit = EncoderConfig(weights="hub:vit_base_patch16_224.augreg_in21k_ft_in1k", pixel_mean=(0.1, 0.2, 0.3),
                             pixel_std=(1.0, 1.0, 1.0))
    assert resolve_normalization(explicit) == explicit
    small = dict(embed_dim=32, depth=1, num_heads=2, patch_size=8)
    encoder = build_encoder(EncoderConfig(**small, pixel_mean=(0.5, 0.5, 0.5), pixel_std=(0.5, 0.5, 0.5)), (16, 16))
    grey = torch.full((1, 3, 16, 16), 0.5)
    assert torch.equal(encoder.normalize(grey), torch.zeros_like(grey))
    assert encoder.normalize(torch.ones(1, 3, 16, 16)).eq(1.0).all()
