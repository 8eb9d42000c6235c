"""Heatmap heads: ViTPose's classic deconvolution decoder and DCPose-style deformable fusion.

``HeatmapDecoder`` turns tokens into K keypoint heatmaps at stride p / 2**num_deconv (4 for
ViT-B/16 with two deconvolutions). ``DeformableHeatmapFusion`` merges the two motion-aware maps
H̄_{t-g}, H̄_{t+g} into the final H̄_t with modulated deformable convolutions at several dilations;
it starts as an exact pass-through of their average.
"""

from __future__ import annotations

import torch
from torch import nn
from torchvision.ops import deform_conv2d


class HeatmapDecoder(nn.Module):
    """ViTPose's classic head: tokens (B, N, D) on a (gh, gw) grid -> heatmaps (B, K, gh*2^n, gw*2^n).

    ``num_deconv`` x (ConvTranspose2d k4 s2 p1, no bias, BatchNorm2d, ReLU), then a 1x1 conv to
    ``num_keypoints`` maps. Initialised like mmpose's TopdownHeatmapSimpleHead (normal std 0.001
    for the convolutions, BatchNorm 1 / 0), so the first predictions are near zero.
    """

    def __init__(self, in_channels: int, num_keypoints: int, deconv_channels: int = 256, num_deconv: int = 2) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        channels = in_channels
        for _ in range(num_deconv):
            layers += [
                nn.ConvTranspose2d(channels, deconv_channels, kernel_size=4, stride=2, padding=1, bias=False),
                nn.BatchNorm2d(deconv_channels),
                nn.ReLU(inplace=True),
            ]
            channels = deconv_channels
        self.deconv = nn.Sequential(*layers)
        self.final = nn.Conv2d(channels, num_keypoints, kernel_size=1)
        for module in self.modules():
            if isinstance(module, (nn.ConvTranspose2d, nn.Conv2d)):
                nn.init.normal_(module.weight, std=0.001)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)

    def forward(self, tokens: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
        batch, num_tokens, dim = tokens.shape
        if num_tokens != grid[0] * grid[1]:
            raise ValueError(f"decoder got {num_tokens} tokens for a {grid[0]}x{grid[1]} grid")
        x = tokens.transpose(1, 2).reshape(batch, dim, grid[0], grid[1])
        return self.final(self.deconv(x))


def depthwise_deform_conv2d(
    x: torch.Tensor,
    offset: torch.Tensor,
    weight: torch.Tensor,
    padding: int,
    dilation: int,
    mask: torch.Tensor,
) -> torch.Tensor:
    """Modulated deformable convolution with groups = offset_groups = channels, stride 1.

    The function ``torchvision.ops.deform_conv2d(x, offset, weight, padding=padding,
    dilation=dilation, mask=mask)`` computes for a depthwise weight (C, 1, k, k), written as
    bilinear ``grid_sample`` (zero outside the map, like torchvision's sampler) of each channel at
    its k*k offset taps. x: (B, C, H, W); offset: (B, 2*C*k*k, H, W) as (dy, dx) pairs per channel
    and tap (torchvision's layout); mask: (B, C*k*k, H, W). Returns (B, C, H, W).
    """
    batch, channels, height, width = x.shape
    k = weight.shape[-1]
    taps = k * k
    if weight.shape != (channels, 1, k, k) or offset.shape[1] != 2 * channels * taps or mask.shape[1] != channels * taps:
        raise ValueError("depthwise_deform_conv2d expects weight (C,1,k,k), offset (B,2Ck²,H,W), mask (B,Ck²,H,W)")
    offset = offset.view(batch, channels, taps, 2, height, width)
    tap_y, tap_x = torch.meshgrid(torch.arange(k), torch.arange(k), indexing="ij")
    tap_y = (tap_y.reshape(taps, 1, 1) * dilation - padding).to(x)
    tap_x = (tap_x.reshape(taps, 1, 1) * dilation - padding).to(x)
    rows = torch.arange(height, dtype=x.dtype, device=x.device).view(1, height, 1)
    cols = torch.arange(width, dtype=x.dtype, device=x.device).view(1, 1, width)
    y = rows + tap_y + offset[:, :, :, 0]
    x_pos = cols + tap_x + offset[:, :, :, 1]
    # align_corners=True puts -1 and 1 on the centres of the first and last pixels.
    grid = torch.stack([x_pos * (2 / max(width - 1, 1)) - 1, y * (2 / max(height - 1, 1)) - 1], dim=-1)
    samples = nn.functional.grid_sample(
        x.reshape(batch * channels, 1, height, width),
        grid.view(batch * channels, taps * height, width, 2),
        mode="bilinear",
        padding_mode="zeros",
        align_corners=True,
    ).view(batch, channels, taps, height, width)
    samples = samples * mask.view(batch, channels, taps, height, width)
    return torch.einsum("bcthw,ct->bchw", samples, weight.view(channels, taps))


class DeformableBranch(nn.Module):
    """One dilation of the deformable fusion.

    Input: features (B, C, h, w) from the fusion trunk; heatmaps (B, K, h, w). Output (B, K, h, w):
    a 3x3 modulated deformable convolution (in float32) of ``heatmaps`` at ``dilation``, one offset set and one
    mask per keypoint channel (offset_groups = K) and one 3x3 kernel per channel (groups = K, so a
    keypoint map is only ever resampled from itself). Offsets and masks are predicted from the
    features by 3x3 convolutions at the same dilation.

    At initialisation it is the identity: offset and mask convolutions are zero (mask = 2 sigmoid(0)
    = 1) and each kernel is 1 at the centre tap, 0 elsewhere.
    """

    def __init__(self, num_keypoints: int, feature_channels: int, dilation: int, kernel_size: int = 3) -> None:
        super().__init__()
        taps = kernel_size * kernel_size
        self.dilation = dilation
        self.padding = dilation * (kernel_size // 2)
        self.offset = nn.Conv2d(
            feature_channels, 2 * num_keypoints * taps, kernel_size, padding=self.padding, dilation=dilation
        )
        self.mask = nn.Conv2d(
            feature_channels, num_keypoints * taps, kernel_size, padding=self.padding, dilation=dilation
        )
        for conv in (self.offset, self.mask):
            nn.init.zeros_(conv.weight)
            nn.init.zeros_(conv.bias)
        identity = torch.zeros(num_keypoints, 1, kernel_size, kernel_size)
        identity[:, :, kernel_size // 2, kernel_size // 2] = 1.0
        self.weight = nn.Parameter(identity)
        self.force_torchvision = False  # the model summary counts FLOPs through torchvision's op

    def forward(self, features: torch.Tensor, heatmaps: torch.Tensor) -> torch.Tensor:
        offset = self.offset(features)
        mask = 2.0 * torch.sigmoid(self.mask(features))  # in (0, 2), exactly 1 at initialisation
        # float32 whatever the autocast: sub-pixel sampling of heatmaps needs the precision, it is
        # cheap, and torchvision's CPU kernel has no bfloat16.
        with torch.autocast(heatmaps.device.type, enabled=False):
            # Same function either way (tests check they agree, gradients included): torchvision's
            # kernel on accelerators, a grid_sample formulation on the CPU, where torchvision's
            # backward pass is ~10x slower (benchmarks/results/training.md).
            cpu_path = heatmaps.device.type == "cpu" and not self.force_torchvision
            conv = depthwise_deform_conv2d if cpu_path else deform_conv2d
            return conv(
                heatmaps.float(),
                offset.float(),
                self.weight.float(),
                padding=self.padding,
                dilation=self.dilation,
                mask=mask.float(),
            )


class DeformableHeatmapFusion(nn.Module):
    """K motion-aware maps H̄_{t+o} (B, N, h, w) -> H̄_t (B, N, h, w), DCPose-style.

    A trunk (two 3x3 conv + ReLU, ``channels`` features) reads the maps and the differences of
    consecutive ones ([prev, next, prev - next] for the paper's pair); each branch (one per
    dilation) deformably convolves their average with offsets and masks predicted from the trunk;
    the branch outputs are averaged. The average (rather than the concatenation) is the input so
    that a pass-through initialisation is a per-channel identity: at initialisation the output is
    the maps' mean up to float rounding.
    """

    def __init__(
        self, num_keypoints: int, channels: int = 64, dilations: tuple[int, ...] = (3, 6, 9, 12, 15),
        num_maps: int = 2,
    ) -> None:
        super().__init__()
        if not dilations:
            raise ValueError("deformable fusion needs at least one dilation (model.head.dilations)")
        if num_maps < 1:
            raise ValueError(f"deformable fusion needs at least one map, got num_maps = {num_maps}")
        self.num_keypoints = num_keypoints
        self.num_maps = num_maps
        self.trunk = nn.Sequential(
            nn.Conv2d((2 * num_maps - 1) * num_keypoints, channels, kernel_size=3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, kernel_size=3, padding=1),
            nn.ReLU(inplace=True),
        )
        self.branches = nn.ModuleList(DeformableBranch(num_keypoints, channels, d) for d in dilations)

    def forward(self, *maps: torch.Tensor) -> torch.Tensor:
        # Shapes compared pairwise, not in a set: traced sizes (ONNX export) do not hash by value.
        if (len(maps) != self.num_maps or any(m.shape != maps[0].shape for m in maps) or maps[0].dim() != 4
                or maps[0].shape[1] != self.num_keypoints):
            raise ValueError(
                f"deformable fusion expects {self.num_maps} (B, {self.num_keypoints}, h, w) maps, got "
                f"{[tuple(m.shape) for m in maps]}"
            )
        differences = [a - b for a, b in zip(maps[:-1], maps[1:])]
        features = self.trunk(torch.cat(list(maps) + differences, dim=1))
        total = maps[0]
        for m in maps[1:]:
            total = total + m
        # 0.5 * (a + b) for the pair: the same float operations as the two-map fusion always did.
        average = total * (1.0 / len(maps)) if len(maps) > 1 else total
        outputs = [branch(features, average) for branch in self.branches]
        return torch.stack(outputs).mean(dim=0)
