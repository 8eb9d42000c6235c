"""The CPU deformable convolution equals torchvision's deform_conv2d, values and gradients."""

import pytest
import torch
from torchvision.ops import deform_conv2d

from spacepose.models.heads import depthwise_deform_conv2d


@pytest.mark.parametrize("dilation", [1, 3, 9])
def test_matches_torchvision(dilation: int):
    torch.manual_seed(dilation)
    b, c, h, w = 2, 3, 12, 10
    inputs = [
        torch.rand(b, c, h, w),
        torch.randn(b, 2 * c * 9, h, w) * 2.3,  # large enough to sample outside the map
        torch.randn(c, 1, 3, 3),
        torch.rand(b, c * 9, h, w) * 2,
    ]
    ref_in = [t.clone().requires_grad_() for t in inputs]
    our_in = [t.clone().requires_grad_() for t in inputs]
    x, off, weight, mask = ref_in
    ref = deform_conv2d(x, off, weight, padding=dilation, dilation=dilation, mask=mask)
    x2, off2, weight2, mask2 = our_in
    ours = depthwise_deform_conv2d(x2, off2, weight2, padding=dilation, dilation=dilation, mask=mask2)
    assert torch.allclose(ours, ref, atol=1e-5)
    upstream = torch.randn_like(ref)
    (ref * upstream).sum().backward()
    (ours * upstream).sum().backward()
    for a, b_ in zip(ref_in, our_in):
        # Bilinear sampling has kinks at integer positions; random offsets almost never hit them.
        close = torch.isclose(a.grad, b_.grad, atol=1e-4, rtol=1e-4)
        assert close.float().mean() > 0.999


def test_rejects_non_depthwise_weight():
    x = torch.rand(1, 2, 5, 5)
    with pytest.raises(ValueError, match="depthwise"):
        depthwise_deform_conv2d(x, torch.zeros(1, 36, 5, 5), torch.zeros(2, 2, 3, 3), 1, 1, torch.ones(1, 18, 5, 5))
