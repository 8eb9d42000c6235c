"""The training loss: weighted heatmap MSE over H̄_t and each neighbour's H̄_{t+o} (MTPose, after ViTPose).

Each term is ViTPose's JointsMSELoss with target weights (mmpose 0.x, use_target_weight=True): the
mean over joints of ``MSELoss(pred_k * w_k, gt_k * w_k)``, which equals, for a map P, target G and
weights w (B, N) on (B, N, h, w) maps::

    L(P, G, w) = 1 / (B N h w) * sum_{b,n,y,x} (w_bn * (P_bnyx - G_bnyx))^2

and the total is ``cfg.final * L(H̄_t, H_t) + sum_o c_o * L(H̄_{t+o}, H_{t+o})`` over the neighbour
offsets o, with c_o = ``cfg.prev`` for past neighbours (o < 0) and ``cfg.next`` for future ones
(the paper's window: ``final``, ``prev``, ``next``), over the terms the model predicts (the
single-frame model predicts only "final").
"""

from __future__ import annotations

import torch

from spacepose.config import LossConfig, window_of


def weighted_mse(pred: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """ViTPose's JointsMSELoss: mean of (w (pred - target))^2; pred, target (B, N, h, w), weight (B, N)."""
    diff = (pred.float() - target.float()) * weight.float()[:, :, None, None]
    return diff.square().mean()


def term_name(offset: int) -> str:
    """The log name of a neighbour's term: "prev" / "next" for the paper's pair, else "t-14", "t+7"."""
    return f"t{offset:+d}"


def _terms(outputs: dict[str, torch.Tensor], offsets: tuple[int, ...], cfg: LossConfig) -> list[tuple[str, torch.Tensor, int, float]]:
    """(name, prediction, frame slot of its target, factor) of every term the outputs hold."""
    window = window_of(offsets)
    target_slot = window.index(0)
    terms = [("final", outputs["final"], target_slot, cfg.final)]
    if "motion" in outputs:
        slots = [s for s in range(len(window)) if s != target_slot]
        pair = len(offsets) == 2 and offsets[0] < 0 < offsets[1]
        for index, (offset, slot) in enumerate(zip(offsets, slots)):
            name = ("prev", "next")[index] if pair else term_name(offset)
            terms.append((name, outputs["motion"][:, index], slot, cfg.prev if offset < 0 else cfg.next))
    return terms


def heatmap_loss(
    outputs: dict[str, torch.Tensor], targets: torch.Tensor, weights: torch.Tensor, cfg: LossConfig,
    offsets: tuple[int, ...] = (-7, 7),
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Weighted sum of the heatmap terms the model predicts, in float32 even under autocast.

    Args:
        outputs: {"final": (B, N, h, w)[, "motion": (B, K, N, h, w)]} from the network.
        targets: (B, F, N, h, w) ground truth, one map per frame of the window (time order).
        weights: (B, F, N) per-keypoint target weights (visibility x inside the map).
        cfg: term weights ``final``, ``prev`` (past neighbours), ``next`` (future ones).
        offsets: the neighbours' frame offsets (``cfg.data.neighbour_offsets``), F = K + 1.
    Returns:
        (total scalar with gradient, {term: detached scalar} for the terms present: "final", then
        "prev" / "next" for the paper's pair, else "t-14", "t+7", ...).
    """
    if "final" not in outputs:
        raise ValueError(f"heatmap_loss: outputs need a 'final' map, got keys {sorted(outputs)}")
    frames = len(offsets) + 1
    if targets.dim() != 5 or targets.shape[1] != frames:
        raise ValueError(f"heatmap_loss: targets must be (B, {frames}, N, h, w) for offsets {list(offsets)}, "
                         f"got {tuple(targets.shape)}")
    if tuple(weights.shape) != tuple(targets.shape[:3]):
        raise ValueError(
            f"heatmap_loss: weights must be {tuple(targets.shape[:3])} (B, F, N), got {tuple(weights.shape)}"
        )
    terms: dict[str, torch.Tensor] = {}
    total = None
    with torch.autocast(targets.device.type, enabled=False):
        for name, pred, slot, factor in _terms(outputs, tuple(offsets), cfg):
            if pred.shape != targets[:, slot].shape:
                raise ValueError(
                    f"heatmap_loss: the {name!r} map is {tuple(pred.shape)}, its target {tuple(targets[:, slot].shape)}"
                )
            term = weighted_mse(pred, targets[:, slot], weights[:, slot])
            terms[name] = term.detach()
            total = factor * term if total is None else total + factor * term
    return total, terms
