"""Parameters and FLOPs of a keypoint network, per stage.

Stages: flow, encoder, fusion, decoders, deformable fusion (the single-frame model has only encoder
and decoders). FLOPs come from one forward pass at batch 1 under
``torch.utils.flop_counter.FlopCounterMode``, attributed by module hierarchy: 2 FLOPs per
multiply-add of matrix products, convolutions and attention, plus deformable convolutions by the
formula in :func:`_deform_conv2d_flops`; element-wise work (norms, activations, RAFT's
grid-sample lookups) is not counted. OpenCV's DIS runs outside torch and has no FLOP count.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
import torchvision.ops  # noqa: F401  (registers torch.ops.torchvision.deform_conv2d)
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from spacepose.config import Config
from spacepose.models.flow import DISFlow, OracleFlow
from spacepose.models.heads import DeformableBranch

# Stage name -> the network attributes that make it up.
STAGES = (
    ("flow", ("flow",)),
    ("encoder", ("encoder",)),
    ("fusion", ("fusion",)),
    ("decoders", ("decoders", "decoder")),
    ("deformable fusion", ("deformable_fusion",)),
)


@dataclass
class StageSummary:
    """One stage: parameter counts and FLOPs (None when not countable), with a note."""

    name: str
    trainable_params: int
    frozen_params: int
    flops: int | None
    note: str = ""


@dataclass
class ModelSummary:
    """Per-stage parameters and FLOPs of one network at one input size (batch 1)."""

    model: str
    preset: str
    input_size: tuple[int, int]
    stages: list[StageSummary] = field(default_factory=list)

    @property
    def trainable_params(self) -> int:
        return sum(s.trainable_params for s in self.stages)

    @property
    def frozen_params(self) -> int:
        return sum(s.frozen_params for s in self.stages)

    @property
    def flops(self) -> int:
        """Total counted FLOPs (stages without a count contribute nothing)."""
        return sum(s.flops or 0 for s in self.stages)

    def as_dict(self) -> dict:
        out = asdict(self)
        out.update(trainable_params=self.trainable_params, frozen_params=self.frozen_params, flops=self.flops)
        return out

    def __str__(self) -> str:
        height, width = self.input_size
        lines = [
            f"{self.model} (preset {self.preset}), input {height}x{width}, batch 1",
            f"{'stage':<18} {'trainable':>12} {'frozen':>12} {'GFLOPs':>9}  note",
        ]
        for s in self.stages:
            flops = "n/a" if s.flops is None else f"{s.flops / 1e9:.3f}"
            lines.append(f"{s.name:<18} {s.trainable_params:>12,} {s.frozen_params:>12,} {flops:>9}  {s.note}")
        lines.append(
            f"{'total':<18} {self.trainable_params:>12,} {self.frozen_params:>12,} {self.flops / 1e9:>9.3f}"
        )
        return "\n".join(lines)


def _deform_conv2d_flops(
    input_shape, weight_shape, offset_shape, mask_shape, bias_shape, *args, out_shape=None, **kwargs
) -> int:
    """FLOPs of torchvision's modulated deformable convolution.

    The convolution proper, 2 B Cout Ho Wo (Cin / groups) kh kw, plus 9 per sampled input value
    (bilinear interpolation: 4 weighted taps = 8, the modulation mask: 1) for B Cin kh kw Ho Wo values.
    """
    batch, in_channels = input_shape[0], input_shape[1]
    out_channels, in_per_group, kernel_h, kernel_w = weight_shape
    out_h, out_w = out_shape[-2], out_shape[-1]
    conv = 2 * batch * out_channels * out_h * out_w * in_per_group * kernel_h * kernel_w
    sampling = 9 * batch * in_channels * kernel_h * kernel_w * out_h * out_w
    return conv + sampling


def _stage_params(model: nn.Module, attributes: tuple[str, ...]) -> tuple[int, int]:
    trainable = frozen = 0
    for attribute in attributes:
        module = getattr(model, attribute, None)
        if module is None:
            continue
        for p in module.parameters():
            if p.requires_grad:
                trainable += p.numel()
            else:
                frozen += p.numel()
    return trainable, frozen


def _count_flops(model: nn.Module, cfg: Config, input_size: tuple[int, int]) -> dict[str, int]:
    """FLOPs per top-level attribute of ``model`` for one triplet of ``input_size``."""
    height, width = input_size
    device = next(model.parameters()).device
    generator = torch.Generator().manual_seed(0)
    images = torch.randint(0, 256, (1, 3, 3, height, width), dtype=torch.uint8, generator=generator).to(device)
    flow = None
    if isinstance(getattr(model, "flow", None), OracleFlow):
        flow = torch.zeros(1, 2, 2, height, width, device=device)
    counter = FlopCounterMode(
        display=False, custom_mapping={torch.ops.torchvision.deform_conv2d: _deform_conv2d_flops}
    )
    was_training = model.training
    model.eval()
    # Count deformable convolutions through torchvision's op (its FLOP formula is registered above)
    # also on the CPU, where the branches otherwise take an equivalent grid_sample path.
    branches = [m for m in model.modules() if isinstance(m, DeformableBranch)]
    for branch in branches:
        branch.force_torchvision = True
    try:
        with torch.no_grad(), counter:
            model(images, flow=flow)
    finally:
        model.train(was_training)
        for branch in branches:
            branch.force_torchvision = False
    # Counts are hierarchical (a module's include its children's). Take, per attribute, its own
    # entry, or for a ModuleList (never called itself) the sum over its elements.
    root = type(model).__name__
    by_depth: dict[str, dict[int, int]] = {}
    for name, counts in counter.get_flop_counts().items():
        parts = name.split(".")
        if len(parts) >= 2 and parts[0] == root:
            depths = by_depth.setdefault(parts[1], {})
            depths[len(parts)] = depths.get(len(parts), 0) + sum(counts.values())
    return {attribute: depths[min(depths)] for attribute, depths in by_depth.items()}

def model_summary(model: nn.Module, cfg: Config, input_size: tuple[int, int] | None = None) -> ModelSummary:
    """Parameters (trainable, frozen) and FLOPs per stage of ``model`` at ``input_size`` (default
    cfg.data.input_size), batch 1. ``str(summary)`` is a table, ``summary.as_dict()`` a dict."""
    if isinstance(model, nn.parallel.DistributedDataParallel):
        model = model.module
    size = tuple(input_size or cfg.data.input_size)
    flops = _count_flops(model, cfg, size)
    summary = ModelSummary(model=type(model).__name__, preset=cfg.name, input_size=size)
    for stage, attributes in STAGES:
        present = [a for a in attributes if getattr(model, a, None) is not None]
        if not present:
            continue
        trainable, frozen = _stage_params(model, tuple(present))
        stage_flops: int | None = sum(flops.get(a, 0) for a in present)
        note = ""
        flow = getattr(model, "flow", None)
        if stage == "flow" and isinstance(flow, DISFlow):
            stage_flops, note = None, f"OpenCV DIS ({flow.preset}) runs outside torch: no FLOP count"
        elif stage == "flow" and isinstance(flow, OracleFlow):
            note = "ground-truth flow supplied"
        elif stage == "flow":
            note = f"{cfg.model.flow.model}, {cfg.model.flow.num_flow_updates} updates, 2 pairs"
        summary.stages.append(StageSummary(stage, trainable, frozen, stage_flops, note))
    return summary
