"""The keypoint networks: the motion-aware model of the paper and its single-frame baseline (N-MA).

``MotionAwareKeypointNet`` (section 3 of the paper, after MTPose), for a window of F = K + 1 frames
at offsets ``window`` (the neighbours' ``offsets`` and 0; the paper's: t-g, t, t+g)::

    images (B, F, 3, H, W)  the window's frames in time order, t at ``target_slot``
      ├─ flow O(I_t, I_{t+o}) for each offset o   frozen estimator, or given as ``flow=``
      ├─ ViT encoder on I_t                      tokens (B, N, D)
      ├─ per neighbour: motion tokens + cross-attention fusion -> decoder -> H̄_{t+o}
      └─ deformable fusion of the K maps         -> H̄_t

``SingleFrameKeypointNet``: the same encoder and one decoder on I_t alone.
Heatmaps are (B, N, H / s, W / s) with s = patch_size / 2**num_deconv (4 in every preset).
"""

from __future__ import annotations

import torch
from torch import nn

from spacepose.config import Config, window_of
from spacepose.models.encoder import ViTEncoder, build_encoder
from spacepose.models.flow import FlowEstimator, build_flow_estimator
from spacepose.models.fusion import MotionFusion
from spacepose.models.heads import DeformableHeatmapFusion, HeatmapDecoder

PAPER_OFFSETS = (-7, 7)


def _check_images(images: torch.Tensor, patch_size: int, frames: int, allow_single: bool = False) -> None:
    """ValueError unless images are a uint8/float (B, F, 3, H, W) window (or (B, 3, H, W) if allowed)."""
    expected = f"(B, {frames}, 3, H, W) (the window's frames in time order; RGB)" + (" or (B, 3, H, W)" if allow_single else "")
    if not isinstance(images, torch.Tensor):
        raise ValueError(f"images: expected a tensor {expected}, got {type(images).__name__}")
    window = images.dim() == 5 and images.shape[1] == frames and images.shape[2] == 3
    single = allow_single and images.dim() == 4 and images.shape[1] == 3
    if not (window or single):
        raise ValueError(f"images: expected {expected}, got {tuple(images.shape)}")
    if images.dtype != torch.uint8 and not images.is_floating_point():
        raise ValueError(f"images: expected uint8 [0, 255] or float [0, 1], got {images.dtype}")
    height, width = images.shape[-2:]
    if height % patch_size or width % patch_size:
        raise ValueError(f"images: size {height}x{width} must be divisible by the patch size {patch_size}")


def _check_flow(flow: torch.Tensor, images: torch.Tensor, neighbours: int) -> None:
    """ValueError unless flow is a float (B, K, 2, H, W) matching the images."""
    batch, height, width = images.shape[0], images.shape[-2], images.shape[-1]
    expected = (batch, neighbours, 2, height, width)
    if not isinstance(flow, torch.Tensor) or tuple(flow.shape) != expected or not flow.is_floating_point():
        got = f"{tuple(flow.shape)} {flow.dtype}" if isinstance(flow, torch.Tensor) else type(flow).__name__
        raise ValueError(f"flow: expected float {expected} (t -> each neighbour; u, v in crop px), got {got}")


class MotionAwareKeypointNet(nn.Module):
    """Motion-aware keypoint heatmaps for the target frame of a window.

    forward(images, flow=None):
        images: (B, F, 3, H, W) uint8 [0, 255] or float [0, 1], RGB, the window's frames in time
            order (F = K + 1; t-g, t, t+g for the paper's window); H, W divisible by the patch size
            (any such size; the position embedding is resampled).
        flow: optional float (B, K, 2, H, W), crop px, t -> each neighbour in ``offsets`` order,
            e.g. cached or ground truth; when given, the flow estimator is skipped (required with
            flow.model = oracle).
        returns {"final": H̄_t (B, N, H/4, W/4), "motion": the neighbours' motion-aware maps
            (B, K, N, H/4, W/4) in ``offsets`` order}, float.

    Args:
        encoder: the ViT on I_t (``build_encoder``); flow: the frozen estimator
            (``build_flow_estimator``); num_keypoints: N.
        offsets: the neighbours' frame offsets, increasing, non-zero (the paper's (-7, 7)).
        flow_scale: flow (crop px) is multiplied by this before the motion embedding. fusion_blocks,
            fusion_heads, fusion_mlp_ratio: the cross-attention fusion; shared_fusion: one fusion for
            every neighbour instead of one each.
        deconv_channels, num_deconv: each decoder's deconvolutions (heatmap stride = patch size /
            2**num_deconv). fusion_channels, dilations: the deformable fusion's trunk width and its
            branches' dilations.

    Submodules (the stages of ``model_summary``): ``flow``, ``encoder``, ``fusion`` (one
    MotionFusion per neighbour, or one when ``shared_fusion``), ``decoders`` (one per neighbour,
    separate weights), ``deformable_fusion``.
    """

    uses_flow = True

    def __init__(
        self,
        encoder: ViTEncoder,
        flow: FlowEstimator,
        num_keypoints: int,
        offsets: tuple[int, ...] = PAPER_OFFSETS,
        flow_scale: float = 0.05,
        fusion_blocks: int = 1,
        fusion_heads: int = 8,
        fusion_mlp_ratio: float = 4.0,
        shared_fusion: bool = False,
        deconv_channels: int = 256,
        num_deconv: int = 2,
        fusion_channels: int = 64,
        dilations: tuple[int, ...] = (3, 6, 9, 12, 15),
    ) -> None:
        super().__init__()
        self.window = window_of(offsets)  # ValueError for offsets that are not non-zero and increasing
        self.offsets = tuple(int(o) for o in offsets)
        self.target_slot = self.window.index(0)
        self.patch_size = encoder.patch_size
        self.flow = flow
        self.encoder = encoder
        dim, neighbours = encoder.embed_dim, len(offsets)
        self.fusion = nn.ModuleList(
            MotionFusion(dim, encoder.patch_size, flow_scale, fusion_blocks, fusion_heads, fusion_mlp_ratio)
            for _ in range(1 if shared_fusion else neighbours)
        )
        self.decoders = nn.ModuleList(
            HeatmapDecoder(dim, num_keypoints, deconv_channels, num_deconv) for _ in range(neighbours)
        )
        self.deformable_fusion = DeformableHeatmapFusion(num_keypoints, fusion_channels, tuple(dilations), neighbours)

    @property
    def neighbour_slots(self) -> tuple[int, ...]:
        """The frame-axis indices of the neighbours, in ``offsets`` order."""
        return tuple(s for s in range(len(self.window)) if s != self.target_slot)

    @torch.no_grad()
    def compute_flow(self, images: torch.Tensor) -> torch.Tensor:
        """Flow of a window batch: (B, F, 3, H, W) -> float32 (B, K, 2, H, W), t -> each neighbour, crop px."""
        _check_images(images, self.patch_size, len(self.window))
        pixels = images if images.dtype == torch.uint8 else images.float() * 255.0  # estimators take [0, 255]
        batch, neighbours = images.shape[0], len(self.offsets)
        target = pixels[:, self.target_slot]
        # Every pair in one call: one larger batch keeps an accelerator busy.
        flow = self.flow(torch.cat([target] * neighbours), torch.cat([pixels[:, s] for s in self.neighbour_slots]))
        return flow.view(neighbours, batch, *flow.shape[1:]).transpose(0, 1).contiguous()

    def forward(self, images: torch.Tensor, flow: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        _check_images(images, self.patch_size, len(self.window))
        if flow is None:
            flow = self.compute_flow(images)
        else:
            _check_flow(flow, images, len(self.offsets))
        tokens, grid = self.encoder(images[:, self.target_slot])
        pos_embed = self.encoder.position_embedding(grid)
        maps = []
        for index, decoder in enumerate(self.decoders):  # index: the neighbour's place in offsets
            fusion = self.fusion[index % len(self.fusion)]
            fused = fusion(tokens, flow[:, index].float(), pos_embed)
            maps.append(decoder(fused, grid))
        final = self.deformable_fusion(*maps)
        return {"final": final, "motion": torch.stack(maps, dim=1)}


class SingleFrameKeypointNet(nn.Module):
    """The N-MA baseline: ViT encoder + one classic decoder on I_t.

    forward(images, flow=None):
        images: (B, F, 3, H, W) window (the frame at ``target_slot``, t, is used) or (B, 3, H, W),
            uint8 or float [0, 1]; ``flow`` is accepted and ignored so callers can treat both
            models alike.
        returns {"final": H̄_t} float (B, N, H/4, W/4).

    Args: encoder (``build_encoder``), num_keypoints N, the decoder's deconv_channels and
    num_deconv, and ``window``, the frame offsets of the samples it is shown (0 included; only the
    target's place in it matters).
    """

    uses_flow = False

    def __init__(self, encoder: ViTEncoder, num_keypoints: int, deconv_channels: int = 256, num_deconv: int = 2,
                 window: tuple[int, ...] = window_of(PAPER_OFFSETS)) -> None:
        super().__init__()
        self.window = tuple(window)
        self.target_slot = self.window.index(0)
        self.patch_size = encoder.patch_size
        self.encoder = encoder
        self.decoder = HeatmapDecoder(encoder.embed_dim, num_keypoints, deconv_channels, num_deconv)

    def forward(self, images: torch.Tensor, flow: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        _check_images(images, self.patch_size, len(self.window), allow_single=True)
        target = images[:, self.target_slot] if images.dim() == 5 else images
        tokens, grid = self.encoder(target)
        return {"final": self.decoder(tokens, grid)}


def build_model(cfg: Config, load_weights: bool = True) -> nn.Module:
    """The network ``cfg`` describes: motion-aware, or single-frame when not cfg.model.motion_aware.

    ``load_weights=False`` ignores ``encoder.weights`` and ``flow.weights`` (random init), for
    rebuilding a model whose state dict comes from a checkpoint, offline. The flow estimator is built
    before the encoder, so a seed gives the same initial weights as it always has.
    """
    model, head, fusion = cfg.model, cfg.model.head, cfg.model.fusion
    if not model.motion_aware:
        encoder = build_encoder(model.encoder, tuple(cfg.data.input_size), load_weights)
        return SingleFrameKeypointNet(encoder, cfg.num_keypoints, head.deconv_channels, head.num_deconv,
                                      window=cfg.data.window)
    flow = build_flow_estimator(model.flow, load_weights)
    encoder = build_encoder(model.encoder, tuple(cfg.data.input_size), load_weights)
    return MotionAwareKeypointNet(
        encoder, flow, cfg.num_keypoints, offsets=cfg.data.neighbour_offsets,
        flow_scale=model.flow.scale, fusion_blocks=fusion.blocks, fusion_heads=fusion.num_heads,
        fusion_mlp_ratio=fusion.mlp_ratio, shared_fusion=fusion.shared,
        deconv_channels=head.deconv_channels, num_deconv=head.num_deconv,
        fusion_channels=head.fusion_channels, dilations=tuple(head.dilations),
    )
