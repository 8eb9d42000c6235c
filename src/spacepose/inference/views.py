"""The network's views of a batch of crops: quarter turns, averaged heatmaps, decoded keypoints."""

from __future__ import annotations

import numpy as np
import torch

from spacepose.config import Config
from spacepose.heatmaps import HeatmapCodec
from spacepose.inference.options import autocast


def rotate_flow(flow: torch.Tensor, quarter_turns: int) -> torch.Tensor:
    """Flow (..., 2, H, W), (u, v) in px, of crops turned by ``torch.rot90(images, k, (-2, -1))``.

    ``rot90`` by one turn sends pixel (x, y) of a W-wide image to (y, W - 1 - x), so the grid is
    turned the same way and each displacement (u, v) becomes (v, -u).
    """
    k = quarter_turns % 4
    turned = torch.rot90(flow, k, dims=(-2, -1))
    u, v = turned.unbind(dim=-3)
    for _ in range(k):
        u, v = v, -u
    return torch.stack([u, v], dim=-3)


def quarter_turns(rotations: int) -> range:
    """The quarter turns (0..3) of ``rotations`` evenly spaced views: 1 -> 0; 2 -> 0, 2; 4 -> 0..3."""
    return range(0, 4, 4 // rotations)


def turned_heatmaps(
    model: torch.nn.Module, images: torch.Tensor, flow: torch.Tensor | None, rotations: int
) -> list[torch.Tensor]:
    """The model's final heatmaps (B, N, h, w), float32, of each of ``rotations`` (1, 2 or 4)
    evenly spaced quarter turns of the crops about their centre, each turned back onto the crop's grid.

    Heatmap pixel centres sit at (i + 0.5) x stride - 0.5 crop px, so a turn of the crop is exactly
    a turn of its heatmap grid. Given flow is turned with the crops (``rotate_flow``).
    """
    views = []
    for k in quarter_turns(rotations):
        turned_flow = None if flow is None else rotate_flow(flow, k)
        maps = model(torch.rot90(images, k, dims=(-2, -1)), flow=turned_flow)["final"].float()
        views.append(torch.rot90(maps, -k, dims=(-2, -1)))
    return views


def turn_averaged_heatmaps(
    model: torch.nn.Module, images: torch.Tensor, flow: torch.Tensor | None, rotations: int
) -> torch.Tensor:
    """The mean of ``turned_heatmaps`` (B, N, h, w): the maps ``eval.test_rotations`` decodes."""
    return view_mean(turned_heatmaps(model, images, flow, rotations))


def view_mean(views: list[torch.Tensor]) -> torch.Tensor:
    """The views' maps summed in view order, then divided by their count (the order fixes the bits)."""
    total = views[0]
    for maps in views[1:]:
        total = total + maps
    return total / len(views)


def infer_keypoints(
    model: torch.nn.Module, images: torch.Tensor, cfg: Config, codec: HeatmapCodec, device: torch.device,
    flow: torch.Tensor | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """uint8 (B, F, 3, H, W) window crops -> keypoints (B, N, 2) crop px and confidence (B, N).

    Runs under ``torch.inference_mode`` and, on CUDA, autocast per ``infer.autocast``;
    heatmaps are averaged over ``cfg.eval.test_rotations`` quarter turns of the crops.
    """
    # The codec decodes on the maps' device, in float32.
    return codec.decode(view_mean(_views_on(model, images, cfg, device, flow)))


def _views_on(model: torch.nn.Module, images: torch.Tensor, cfg: Config, device: torch.device,
              flow: torch.Tensor | None) -> list[torch.Tensor]:
    """``turned_heatmaps`` of the crops moved to ``device``, under inference mode and autocast."""
    images = images.to(device, non_blocking=True)
    if flow is not None:
        flow = flow.to(device, non_blocking=True)
    with torch.inference_mode(), autocast(device, cfg):
        return turned_heatmaps(model, images, flow, cfg.eval.test_rotations)


def infer_view_keypoints(
    model: torch.nn.Module, images: torch.Tensor, cfg: Config, codec: HeatmapCodec, device: torch.device,
    flow: torch.Tensor | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """As ``infer_keypoints``, with each view's own decoded keypoints beside the averaged maps':
    (keypoints (B, N, 2), confidence (B, N), view keypoints (V, B, N, 2), view confidence (V, B, N)),
    crop px, V = ``cfg.eval.test_rotations``."""
    views = _views_on(model, images, cfg, device, flow)
    keypoints, confidence = codec.decode(view_mean(views))
    view_keypoints, view_confidence = codec.decode(torch.stack(views))
    return keypoints, confidence, view_keypoints, view_confidence
