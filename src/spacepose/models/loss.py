"""The training loss: weighted heatmap MSE over H̄_t, H̄_{t-g} and H̄_{t+g} (MTPose, after ViTPose).

Each term is ViTPose's JointsMSELoss with target weights (mmpose 0.x, use_target_weight=True): the
mean over joints of ``MSELoss(pred_k * w_k, gt_k * w_k)``, which equals, for a map P, target G and
weights w (B, K) on (B, K, h, w) maps::

    L(P, G, w) = 1 / (B K h w) * sum_{b,k,y,x} (w_bk * (P_bkyx - G_bkyx))^2

and the total is ``cfg.final * L(H̄_t, H_t) + cfg.prev * L(H̄_{t-g}, H_{t-g}) + cfg.next * L(H̄_{t+g}, H_{t+g})``,
over the terms the model predicts (the single-frame model predicts only "final").
"""

from __future__ import annotations

import torch

from spacepose.config import LossConfig

# Output key -> index of its target in the triplet axis (t-g, t, t+g).
TARGET_INDEX = {"final": 1, "prev": 0, "next": 2}


def weighted_mse(pred: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """ViTPose's JointsMSELoss: mean of (w (pred - target))^2; pred, target (B, K, h, w), weight (B, K)."""
    diff = (pred.float() - target.float()) * weight.float()[:, :, None, None]
    return diff.square().mean()


def heatmap_loss(
    outputs: dict[str, torch.Tensor], targets: torch.Tensor, weights: torch.Tensor, cfg: LossConfig
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Weighted sum of the heatmap terms the model predicts, in float32 even under autocast.

    Args:
        outputs: {"final": (B, K, h, w)[, "prev": ..., "next": ...]} from the network.
        targets: (B, 3, K, h, w) ground truth [H_{t-g}, H_t, H_{t+g}].
        weights: (B, 3, K) per-keypoint target weights (visibility x inside the map).
        cfg: term weights ``final``, ``prev``, ``next``.
    Returns:
        (total scalar with gradient, {term: detached scalar} for the terms present).
    """
    if "final" not in outputs:
        raise ValueError(f"heatmap_loss: outputs need a 'final' map, got keys {sorted(outputs)}")
    if targets.dim() != 5 or targets.shape[1] != 3:
        raise ValueError(f"heatmap_loss: targets must be (B, 3, K, h, w), got {tuple(targets.shape)}")
    if tuple(weights.shape) != tuple(targets.shape[:3]):
        raise ValueError(
            f"heatmap_loss: weights must be {tuple(targets.shape[:3])} (B, 3, K), got {tuple(weights.shape)}"
        )
    factors = {"final": cfg.final, "prev": cfg.prev, "next": cfg.next}
    terms: dict[str, torch.Tensor] = {}
    total = None
    with torch.autocast(targets.device.type, enabled=False):
        for key, index in TARGET_INDEX.items():
            if key not in outputs:
                continue
            pred = outputs[key]
            if pred.shape != targets[:, index].shape:
                raise ValueError(
                    f"heatmap_loss: outputs[{key!r}] is {tuple(pred.shape)}, "
                    f"its target {tuple(targets[:, index].shape)}"
                )
            term = weighted_mse(pred, targets[:, index], weights[:, index])
            terms[key] = term.detach()
            total = factors[key] * term if total is None else total + factors[key] * term
    return total, terms
