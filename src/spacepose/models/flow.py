"""Frozen optical-flow estimators behind one interface.

Every estimator maps a pair of RGB images to the dense flow from the first to the second::

    flow = estimator(image_t, image_n)
    image_t, image_n: (B, 3, H, W), uint8 or float in [0, 255], RGB, same shape and device
    flow:             (B, 2, H, W) float32 on the same device, crop pixels; channel 0 = u (x),
                      1 = v (y); the content at (x, y) in image_t is at (x + u, y + v) in image_n

Estimators are frozen: parameters have requires_grad False, forward runs under torch.no_grad()
with autocast disabled (the flow is float32 whatever the training precision), and the module stays
in eval mode through ``model.train()`` (RAFT's context encoder has BatchNorm).

- :class:`RAFTFlow`: torchvision's RAFT (large or small). Inputs are scaled to [-1, 1] as its
  weights expect, replicate-padded at the bottom and right to sides that are multiples of 8 and at
  least 128 px (RAFT gives NaN below 128), and the flow is cropped back, so any size works.
- :class:`DISFlow`: OpenCV's DIS on grayscale, on the CPU, one pair at a time; no weights.
- :class:`OracleFlow`: stands for ground-truth flow supplied to the network's
  ``forward(images, flow=...)``; calling it is an error.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from spacepose.config import FlowConfig
from spacepose.weights import FileWeights, HubWeights, WeightsError, parse_weights

RAFT_MIN_SIDE = 128  # torchvision's RAFT weights list min_size (128, 128); below it the flow is NaN
RAFT_MULTIPLE = 8  # RAFT works at 1/8 resolution

DIS_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}


def check_image_pair(image_t: torch.Tensor, image_n: torch.Tensor) -> None:
    """ValueError unless both are (B, 3, H, W) tensors of one shape, with H, W >= 1."""
    for name, image in (("image_t", image_t), ("image_n", image_n)):
        if not isinstance(image, torch.Tensor) or image.dim() != 4 or image.shape[1] != 3:
            shape = tuple(image.shape) if isinstance(image, torch.Tensor) else type(image).__name__
            raise ValueError(f"flow estimator: {name} must be (B, 3, H, W), got {shape}")
    if image_t.shape != image_n.shape:
        raise ValueError(
            f"flow estimator: image_t {tuple(image_t.shape)} and image_n {tuple(image_n.shape)} differ in shape"
        )
    if image_t.shape[-1] < 1 or image_t.shape[-2] < 1:
        raise ValueError(f"flow estimator: empty images {tuple(image_t.shape)}")


class FlowEstimator(nn.Module):
    """Base of the frozen flow estimators: always in eval mode, no gradients."""

    def train(self, mode: bool = True) -> FlowEstimator:
        return super().train(False)  # frozen: BatchNorm statistics and dropout never train


class RAFTFlow(FlowEstimator):
    """torchvision's RAFT, frozen, with random weights (``build_flow_estimator`` loads them).

    Args:
        variant: "raft_large" (5.3 M parameters) or "raft_small" (1.0 M).
        num_flow_updates: recurrent refinement iterations (12 in torchvision's evaluation).
    """

    def __init__(self, variant: str = "raft_large", num_flow_updates: int = 12) -> None:
        super().__init__()
        if num_flow_updates < 1:
            raise ValueError(f"num_flow_updates = {num_flow_updates}; expected >= 1")
        self.variant = variant
        self.num_flow_updates = num_flow_updates
        self.raft = _raft_factory(variant)[0](weights=None)
        self.raft.requires_grad_(False)
        self.raft.eval()

    def forward(self, image_t: torch.Tensor, image_n: torch.Tensor) -> torch.Tensor:
        check_image_pair(image_t, image_n)
        height, width = image_t.shape[-2:]
        with torch.no_grad(), torch.autocast(image_t.device.type, enabled=False):
            x_t = _pad_for_raft(_to_unit_range(image_t))
            x_n = _pad_for_raft(_to_unit_range(image_n))
            flow = self.raft(x_t, x_n, num_flow_updates=self.num_flow_updates)[-1]
        return flow[:, :, :height, :width].float().contiguous()


def _to_unit_range(image: torch.Tensor) -> torch.Tensor:
    """uint8 or float [0, 255] -> float32 [-1, 1], the range of torchvision's RAFT weights."""
    return image.float() / 127.5 - 1.0


def _pad_for_raft(image: torch.Tensor) -> torch.Tensor:
    """Replicate-pad bottom and right to sides that are multiples of 8 and at least 128.

    Padding at the far sides keeps pixel coordinates, so cropping ``[:H, :W]`` undoes it; replicated
    borders keep RAFT's features from seeing an artificial black edge.
    """
    height, width = image.shape[-2:]
    target_h = max(RAFT_MIN_SIDE, -(-height // RAFT_MULTIPLE) * RAFT_MULTIPLE)
    target_w = max(RAFT_MIN_SIDE, -(-width // RAFT_MULTIPLE) * RAFT_MULTIPLE)
    if (target_h, target_w) == (height, width):
        return image
    return F.pad(image, (0, target_w - width, 0, target_h - height), mode="replicate")


def _raft_factory(variant: str):
    """(torchvision builder, its default weights) of a RAFT variant; ValueError for another name."""
    from torchvision.models.optical_flow import (
        Raft_Large_Weights,
        Raft_Small_Weights,
        raft_large,
        raft_small,
    )

    if variant == "raft_large":
        return raft_large, Raft_Large_Weights.DEFAULT
    if variant == "raft_small":
        return raft_small, Raft_Small_Weights.DEFAULT
    raise ValueError(f"RAFT variant {variant!r}; expected raft_large or raft_small")


def load_raft_weights(flow: RAFTFlow, weights: str) -> None:
    """Load ``weights`` into ``flow``: "hub" for torchvision's default weights (downloaded, or from
    torch's cache), else the path of a torchvision RAFT state dict. ValueError saying what to do
    when the hub cannot be reached or the file does not fit."""
    source = parse_weights(weights)
    if isinstance(source, FileWeights):
        _load_raft_file(flow.raft, source.path, flow.variant)
        return
    if not isinstance(source, HubWeights) or source.name not in (None, flow.variant):
        raise WeightsError(f"model.flow.weights = {weights}: expected hub (torchvision's {flow.variant} weights) "
                           "or the path of a torchvision RAFT state dict")
    default = _raft_factory(flow.variant)[1]
    try:
        state_dict = default.get_state_dict(progress=False)
    except Exception as exc:  # URLError, OSError, hash mismatch...
        raise WeightsError(
            f"model.flow.weights = hub: could not get torchvision's {flow.variant} weights ({exc}). "
            f"Offline, download {default.url} elsewhere and set model.flow.weights to the file's path."
        ) from None
    flow.raft.load_state_dict(state_dict)


def _load_raft_file(model: nn.Module, path: Path, variant: str) -> None:
    """Load a torchvision RAFT state dict file into ``model`` (strict), or WeightsError naming it."""
    if not path.is_file():
        raise WeightsError(f"model.flow.weights: file {path} does not exist")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # unpickling errors come in many types
        raise WeightsError(f"{path}: not a readable torch checkpoint (loaded with weights_only=True): {exc}") from None
    for key in ("state_dict", "model"):
        if isinstance(obj, dict) and isinstance(obj.get(key), dict):
            obj = obj[key]
    if not isinstance(obj, dict) or not any(isinstance(v, torch.Tensor) for v in obj.values()):
        raise WeightsError(f"{path}: expected a torchvision {variant} state dict, got {type(obj).__name__}")
    state_dict = {k.removeprefix("module."): v for k, v in obj.items() if isinstance(v, torch.Tensor)}
    expected = model.state_dict()
    missing = [k for k in expected if k not in state_dict]
    unexpected = [k for k in state_dict if k not in expected]
    mismatched = [k for k in expected if k in state_dict and state_dict[k].shape != expected[k].shape]
    if missing or unexpected or mismatched:
        raise WeightsError(
            f"{path}: not a torchvision {variant} state dict: {len(missing)} missing keys "
            f"{missing[:3]}, {len(unexpected)} unexpected {unexpected[:3]}, {len(mismatched)} of another "
            f"shape {mismatched[:3]} (is it the other RAFT variant, model.flow.model?)"
        )
    model.load_state_dict(state_dict)


class DISFlow(FlowEstimator):
    """OpenCV's Dense Inverse Search flow on grayscale images, on the CPU.

    Args:
        preset: "medium" (the default), "fast" or "ultrafast". Measured on 128 x 128 textured
            crops, one thread: pure sub-pixel shifts, median end-point error 0.05 px (medium),
            0.15 px (fast), 0.15 px (ultrafast); rotation + scale + shift, mean error 0.28, 0.34,
            0.66 px; time per pair 2.1, 0.45, 0.2 ms. Medium's extra 2 ms is small beside the
            encoder, so it is the default.

    The batch is processed pair by pair in NumPy; the flow comes back on the input's device.
    """

    def __init__(self, preset: str = "medium") -> None:
        super().__init__()
        if preset not in DIS_PRESETS:
            raise ValueError(f"DIS preset {preset!r}; expected one of {', '.join(DIS_PRESETS)}")
        self.preset = preset

    def forward(self, image_t: torch.Tensor, image_n: torch.Tensor) -> torch.Tensor:
        check_image_pair(image_t, image_n)
        # A fresh OpenCV object per call: cheap, and keeps the module picklable and copyable.
        dis = cv2.DISOpticalFlow_create(DIS_PRESETS[self.preset])
        gray_t, gray_n = _to_gray_uint8(image_t), _to_gray_uint8(image_n)
        flows = [dis.calc(a, b, None) for a, b in zip(gray_t, gray_n)]  # each (H, W, 2) float32
        flow = torch.from_numpy(np.stack(flows)).permute(0, 3, 1, 2)
        return flow.to(device=image_t.device, dtype=torch.float32).contiguous()


def _to_gray_uint8(images: torch.Tensor) -> np.ndarray:
    """(B, 3, H, W) uint8 or float [0, 255] RGB -> (B, H, W) uint8 grayscale (ITU-R 601 weights)."""
    with torch.no_grad():
        weights = torch.tensor([0.299, 0.587, 0.114], device=images.device).view(1, 3, 1, 1)
        gray = (images.float() * weights).sum(dim=1).round().clamp_(0, 255)
    return gray.to(torch.uint8).cpu().numpy()


class OracleFlow(FlowEstimator):
    """Placeholder for ground-truth flow: the network takes it as ``forward(images, flow=...)``."""

    def forward(self, image_t: torch.Tensor, image_n: torch.Tensor) -> torch.Tensor:
        raise ValueError(
            "model.flow.model = oracle estimates nothing: pass the ground-truth flow to the network as "
            "forward(images, flow=batch['flow']) (TripletDataset(..., with_flow=True) provides it), "
            "or choose raft_large, raft_small or dis"
        )


def build_flow_estimator(cfg: FlowConfig, load_weights: bool = True) -> FlowEstimator:
    """The estimator named by ``cfg.model`` with its iterations, and ``cfg.weights`` loaded unless
    ``load_weights`` is False (random RAFT weights: tests, speed measurements, or a checkpoint that
    brings them)."""
    if cfg.model in ("raft_large", "raft_small"):
        flow = RAFTFlow(cfg.model, cfg.num_flow_updates)
        if load_weights and cfg.weights is not None:
            load_raft_weights(flow, cfg.weights)
        return flow
    if cfg.model == "dis":
        return DISFlow()
    if cfg.model == "oracle":
        return OracleFlow()
    raise ValueError(f"model.flow.model = {cfg.model!r}; expected raft_large, raft_small, dis or oracle")
