"""The cross-attention fusion: image tokens are the queries, motion tokens the keys and values, and
the image stream is residual. (The deformable fusion's identity at initialisation is pinned in
test_models_network.py.)"""

from __future__ import annotations

import torch

from spacepose.models.fusion import CrossAttentionBlock, MotionFusion

DIM, HEADS = 32, 4


def _block() -> CrossAttentionBlock:
    torch.manual_seed(0)
    return CrossAttentionBlock(DIM, HEADS, mlp_ratio=2.0).eval()


def test_the_output_has_one_token_per_image_token_whatever_the_motion_tokens():
    block = _block()
    image, motion = torch.randn(2, 6, DIM), torch.randn(2, 11, DIM)
    assert block(image, motion).shape == (2, 6, DIM)  # queries decide the count: a swap would give 11


def test_motion_tokens_act_as_an_unordered_set_of_keys_and_values():
    block = _block()
    image, motion = torch.randn(1, 6, DIM), torch.randn(1, 9, DIM)
    out = block(image, motion)
    # Reordering the keys/values leaves every query's answer unchanged ...
    torch.testing.assert_close(block(image, motion[:, torch.randperm(9)]), out)
    # ... while reordering the queries reorders the answers: image tokens are the queries.
    order = torch.randperm(6)
    torch.testing.assert_close(block(image[:, order], motion), out[:, order])


def test_motion_changes_the_output_only_through_the_attention():
    block = _block()
    image = torch.randn(1, 6, DIM)
    first, second = torch.randn(1, 6, DIM), torch.randn(1, 6, DIM)
    assert not torch.allclose(block(image, first), block(image, second))
    with torch.no_grad():
        block.attn.proj.weight.zero_()
        block.attn.proj.bias.zero_()
    torch.testing.assert_close(block(image, first), block(image, second), rtol=0, atol=0)


def test_the_image_stream_is_residual():
    block = _block()
    with torch.no_grad():
        block.attn.proj.weight.zero_()
        block.attn.proj.bias.zero_()
        block.mlp.fc2.weight.zero_()
        block.mlp.fc2.bias.zero_()
    image, motion = torch.randn(2, 6, DIM), torch.randn(2, 6, DIM)
    torch.testing.assert_close(block(image, motion), image, rtol=0, atol=0)


def test_motion_fusion_embeds_the_flow_on_the_image_grid():
    torch.manual_seed(0)
    fusion = MotionFusion(DIM, patch_size=8, flow_scale=0.05, blocks=1, num_heads=HEADS, mlp_ratio=2.0).eval()
    tokens, pos = torch.randn(1, 4 * 6, DIM), torch.randn(1, 4 * 6, DIM)
    flow = torch.randn(1, 2, 32, 48)
    out = fusion(tokens, flow, pos)
    assert out.shape == tokens.shape
    moved = flow.clone()
    moved[..., :8, :8] += 5.0  # the flow of the first patch only
    changed = (fusion(tokens, moved, pos) - out).abs().sum(dim=-1)[0]
    assert (changed > 0).all()  # every image token attends to the changed motion token
