"""Crop jitter laws: which distribution ``data.augment``'s scale, shift and rotation ranges are drawn from.

``data.augment.jitter_law``:

- "uniform" (spacepose's, ``augment.sample_crop_jitter``): scale uniform in [1 - s, 1 + s], shift
  uniform in [-f, f]^2 (fractions of the crop side), rotation uniform in [-r, r] degrees.
- "mmpose": mmpose 0.x's ``TopDownGetRandomScaleRotation`` (ViTPose's training pipeline), with
  ``scale`` as its scale_factor sf and ``rotation_deg`` as its rot_factor rf::

      s = clip(randn * sf + 1, 1 - sf, 1 + sf)
      r = clip(randn * rf, -2 rf, 2 rf)   if rand <= rot_prob   else 0

  so rf is a standard deviation (a normal draw clipped at two of them), not a bound. A centre
  shift, which ViTPose's COCO pipeline does not have, follows mmpose's
  ``TopDownRandomShiftBboxCenter``: uniform in [-f, f]^2 with probability ``MMPOSE_SHIFT_PROB``.

``data.augment.rotation_prob`` is the share of crops that are rotated, under either law (mmpose's
rot_prob; ViTPose keeps its default 0.6). Under "uniform" at rotation_prob 1 nothing more is
drawn, so the draws are exactly ``augment.sample_crop_jitter``'s.

Each law comes twice, with the same distribution: per sample from a numpy Generator (the
per-sample loader, ``samples.TripletDataset``) and for a batch from a torch Generator (the cached
loader, ``cache``). ``sample_crop_jitter_for`` and ``sample_crop_jitter_batch_for`` pick the law of
the config, so each loader has one call to make.
"""

from __future__ import annotations

import numpy as np
import torch

from spacepose.config import AugmentConfig
from spacepose.data.augment import (
    CropJitter,
    sample_crop_jitter,
    sample_crop_jitter_batch,
)

MMPOSE_SHIFT_PROB = 0.3  # mmpose 0.x TopDownRandomShiftBboxCenter's default prob


def sample_crop_jitter_for(rng: np.random.Generator, cfg: AugmentConfig) -> CropJitter:
    """One sample's crop jitter under ``cfg.jitter_law`` (module docstring)."""
    if cfg.jitter_law == "mmpose":
        return sample_crop_jitter_mmpose(rng, cfg)
    jitter = sample_crop_jitter(rng, cfg)
    if cfg.rotation_prob >= 1.0:
        return jitter
    rotation = jitter.rotation_deg if rng.random() < cfg.rotation_prob else 0.0
    return CropJitter(jitter.scale, jitter.shift, rotation)


def sample_crop_jitter_batch_for(
    count: int, cfg: AugmentConfig, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``count`` samples' crop jitter under ``cfg.jitter_law``: (scale (B,), shift (B, 2),
    rotation_deg (B,)) float64 on the CPU, as ``augment.sample_crop_jitter_batch`` returns."""
    if cfg.jitter_law == "mmpose":
        return sample_crop_jitter_mmpose_batch(count, cfg, generator)
    scale, shift, rotation = sample_crop_jitter_batch(count, cfg, generator)
    if cfg.rotation_prob >= 1.0:
        return scale, shift, rotation
    rotated = torch.rand(count, generator=generator, dtype=torch.float64) < cfg.rotation_prob
    return scale, shift, torch.where(rotated, rotation, torch.zeros_like(rotation))


def sample_crop_jitter_mmpose(rng: np.random.Generator, cfg: AugmentConfig) -> CropJitter:
    """mmpose 0.x's law for one sample, drawn in mmpose's order (scale, rotation, its coin; then
    the shift's coin and offsets when ``cfg.shift`` > 0)."""
    sf, rf = cfg.scale, cfg.rotation_deg
    scale = float(np.clip(rng.standard_normal() * sf + 1.0, 1.0 - sf, 1.0 + sf))
    rotation = float(np.clip(rng.standard_normal() * rf, -2.0 * rf, 2.0 * rf))
    if not rng.random() <= cfg.rotation_prob:
        rotation = 0.0
    shift = (0.0, 0.0)
    if cfg.shift > 0 and rng.random() < MMPOSE_SHIFT_PROB:
        offsets = rng.uniform(-cfg.shift, cfg.shift, size=2)
        shift = (float(offsets[0]), float(offsets[1]))
    return CropJitter(scale, shift, rotation)


def sample_crop_jitter_mmpose_batch(
    count: int, cfg: AugmentConfig, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """mmpose 0.x's law for ``count`` samples (same distribution as ``sample_crop_jitter_mmpose``,
    other draws): (scale (B,), shift (B, 2), rotation_deg (B,)) float64 on the CPU."""
    sf, rf = cfg.scale, cfg.rotation_deg

    def normal(shape: tuple[int, ...]) -> torch.Tensor:
        return torch.randn(shape, generator=generator, dtype=torch.float64)

    def uniform(shape: tuple[int, ...]) -> torch.Tensor:
        return torch.rand(shape, generator=generator, dtype=torch.float64)

    scale = (normal((count,)) * sf + 1.0).clamp(1.0 - sf, 1.0 + sf)
    rotation = (normal((count,)) * rf).clamp(-2.0 * rf, 2.0 * rf)
    rotation = torch.where(uniform((count,)) <= cfg.rotation_prob, rotation, torch.zeros_like(rotation))
    shift = torch.zeros(count, 2, dtype=torch.float64)
    if cfg.shift > 0:
        shifted = uniform((count, 1)) < MMPOSE_SHIFT_PROB
        shift = torch.where(shifted, (2.0 * uniform((count, 2)) - 1.0) * cfg.shift, shift)
    return scale, shift, rotation
