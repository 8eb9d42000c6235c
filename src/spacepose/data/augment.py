"""Training augmentation of a triplet; every draw comes from a numpy Generator passed in.

Geometry (``CropJitter``): scale, shift and in-plane rotation of the crop, composed into the one
affine that all three frames share (``crop.crop_affine``), so the motion between them is kept and
keypoints, flow and predictions move with the same transform. No flips: a mirrored spacecraft is
not a valid view of a chiral body.

Photometry (``Photometric``), in the order a camera applies it: blur (optics), then one tone curve
of gamma, contrast around the triplet's mean brightness and a brightness gain (exposure), then
Gaussian sensor noise. Brightness is a gain, not an offset: black space stays (near) black, and a
darker exposure dims the spacecraft's shadowed side instead of clipping it away (an offset of
-0.2 on the mostly dark crops of a space scene erased every pixel below ~20 % of full range, and
the cpu preset then learned at half the speed: benchmarks/results/training.md). The blur and tone
curve are shared by the three frames (one camera, a second apart: the same exposure, which also
keeps the brightness constancy the flow estimator relies on); the noise is drawn independently per frame, as sensor noise is. Frames that are the
same image (clamped edges, single-frame mode) are augmented once, so they stay identical.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from spacepose.config import AugmentConfig

# Standard-normal quantiles at the centres of 256 equal-probability bins, rescaled to unit
# variance: indexing them with uniform random bytes draws Gaussian noise ~10x faster than
# Generator.standard_normal (8 bits of noise is all an 8-bit image can hold).
_NORMAL_BINS = np.array([NormalDist().inv_cdf((k + 0.5) / 256.0) for k in range(256)])
_NORMAL_BINS /= _NORMAL_BINS.std()


@dataclass(frozen=True)
class CropJitter:
    """Crop geometry jitter: side multiplier, centre shift (fractions of the side, image axes),
    in-plane rotation in degrees. The default is the identity."""

    scale: float = 1.0
    shift: tuple[float, float] = (0.0, 0.0)
    rotation_deg: float = 0.0


@dataclass(frozen=True)
class Photometric:
    """Photometric parameters of one triplet. gamma, contrast: factors (1 = none); brightness:
    exposure gain minus 1 (0 = none, 0.2 = 20 % brighter); noise_std: sensor noise sigma, fraction
    of full range; blur_sigma: Gaussian blur in crop px (0 = none)."""

    gamma: float = 1.0
    contrast: float = 1.0
    brightness: float = 0.0
    noise_std: float = 0.0
    blur_sigma: float = 0.0


def sample_crop_jitter(rng: np.random.Generator, cfg: AugmentConfig) -> CropJitter:
    """Uniform draws: scale in [1 - s, 1 + s], shift in [-f, f]^2, rotation in [-r, r] degrees."""
    scale = rng.uniform(1.0 - cfg.scale, 1.0 + cfg.scale)
    shift = rng.uniform(-cfg.shift, cfg.shift, size=2)
    rotation = rng.uniform(-cfg.rotation_deg, cfg.rotation_deg)
    return CropJitter(float(scale), (float(shift[0]), float(shift[1])), float(rotation))


def sample_photometric(rng: np.random.Generator, cfg: AugmentConfig) -> Photometric:
    """Uniform draws within the config's ranges; blur with probability ``blur_prob``."""
    gamma = rng.uniform(1.0 - cfg.gamma, 1.0 + cfg.gamma)
    contrast = rng.uniform(1.0 - cfg.contrast, 1.0 + cfg.contrast)
    brightness = rng.uniform(-cfg.brightness, cfg.brightness)
    noise_std = rng.uniform(0.0, cfg.noise_std)
    blur = rng.uniform(0.0, cfg.blur_sigma) if rng.random() < cfg.blur_prob else 0.0
    return Photometric(float(gamma), float(contrast), float(brightness), float(noise_std), float(blur))


def tone_curve(params: Photometric, mean: float) -> np.ndarray:
    """uint8 (256,) lookup table: x -> clip(((x^gamma - m) * contrast + m) * (1 + brightness)), x in [0, 1],
    where m = mean^gamma is the pivot (``mean`` the frames' mean intensity in [0, 1])."""
    x = np.arange(256, dtype=np.float64) / 255.0
    pivot = mean**params.gamma
    y = ((x**params.gamma - pivot) * params.contrast + pivot) * (1.0 + params.brightness)
    return np.clip(np.rint(y * 255.0), 0, 255).astype(np.uint8)


def add_noise(image: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    """uint8 image + Gaussian noise of sigma ``std`` (fraction of full range), saturated to uint8."""
    table = np.rint(_NORMAL_BINS * std * 255.0).astype(np.int16)
    if not table.any():
        return image
    random_bytes = np.frombuffer(rng.bytes(image.size), dtype=np.uint8).reshape(image.shape)
    return cv2.add(image, cv2.LUT(random_bytes, table), dtype=cv2.CV_8U)


def apply_photometric(images: list[np.ndarray], params: Photometric, rng: np.random.Generator) -> list[np.ndarray]:
    """Augment the distinct frames of one triplet: a list of uint8 (H, W, 3) crops -> new crops.

    Blur and tone curve are shared; noise is drawn per image from ``rng`` in list order.
    """
    if params.blur_sigma >= 0.1:
        images = [cv2.GaussianBlur(image, (0, 0), params.blur_sigma) for image in images]
    mean = float(np.mean([cv2.mean(image)[:3] for image in images])) / 255.0
    lut = tone_curve(params, mean)
    images = [cv2.LUT(image, lut) for image in images]
    return [add_noise(image, params.noise_std, rng) for image in images]


# ----------------------------------------------------------------------------------------------
# The same augmentation for whole batches of tensors (the cached-sample path, spacepose.data.cache)


def sample_crop_jitter_batch(
    count: int, cfg: AugmentConfig, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``sample_crop_jitter`` for ``count`` samples: (scale (B,), shift (B, 2), rotation_deg (B,)),
    float64 on the CPU, uniform in the same ranges."""

    def uniform(shape: tuple[int, ...], low: float, high: float) -> torch.Tensor:
        return low + (high - low) * torch.rand(shape, generator=generator, dtype=torch.float64)

    scale = uniform((count,), 1.0 - cfg.scale, 1.0 + cfg.scale)
    shift = uniform((count, 2), -cfg.shift, cfg.shift)
    rotation = uniform((count,), -cfg.rotation_deg, cfg.rotation_deg)
    return scale, shift, rotation


def apply_photometric_batch(
    images: torch.Tensor, same_as_target: torch.Tensor, cfg: AugmentConfig, generator: torch.Generator
) -> torch.Tensor:
    """``sample_photometric`` + ``apply_photometric`` for a batch of triplets, on their device.

    images: (B, F, 3, H, W) float in [0, 1] (F frames of a triplet, the target at F // 2);
    same_as_target: (B, F) bool, frames that are frame t itself (clamped edges): they get the
    target's noise, so they stay identical, as in the per-sample path. Blur (probability
    ``blur_prob``) and the tone curve are shared by a triplet's frames, noise is drawn per frame.
    One difference from ``apply_photometric``: the pivot ``m`` is the mean over all F frames, so a
    repeated frame counts twice. Returns float (B, F, 3, H, W) in [0, 1] (not yet quantised).
    """
    batch, frames = images.shape[:2]
    device = images.device

    def uniform(shape: tuple[int, ...], low: float, high: float) -> torch.Tensor:
        return (low + (high - low) * torch.rand(shape, generator=generator, dtype=torch.float64)).to(device)

    gamma = uniform((batch,), 1.0 - cfg.gamma, 1.0 + cfg.gamma)
    contrast = uniform((batch,), 1.0 - cfg.contrast, 1.0 + cfg.contrast)
    brightness = uniform((batch,), -cfg.brightness, cfg.brightness)
    noise_std = uniform((batch,), 0.0, cfg.noise_std)
    blur_sigma = uniform((batch,), 0.0, cfg.blur_sigma)
    blurred = uniform((batch,), 0.0, 1.0) < cfg.blur_prob
    blur_sigma = torch.where(blurred & (blur_sigma >= 0.1), blur_sigma, torch.zeros_like(blur_sigma))

    out = images
    if bool((blur_sigma > 0).any()):
        out = _blur_batch(out, blur_sigma)
    view = (batch, 1, 1, 1, 1)
    mean = out.mean(dim=(1, 2, 3, 4)).double().clamp_min(1e-6)
    pivot = mean ** gamma
    g = gamma.to(out.dtype).view(view)
    out = (out.clamp_min(0.0) ** g - pivot.to(out.dtype).view(view)) * contrast.to(out.dtype).view(view)
    out = (out + pivot.to(out.dtype).view(view)) * (1.0 + brightness).to(out.dtype).view(view)
    noise = torch.randn(out.shape, generator=generator, dtype=out.dtype).to(device)
    target_noise = noise[:, frames // 2 : frames // 2 + 1].expand_as(noise)
    noise = torch.where(same_as_target.to(device).view(batch, frames, 1, 1, 1), target_noise, noise)
    out = out + noise * noise_std.to(out.dtype).view(view)
    return out.clamp(0.0, 1.0)


def _blur_batch(images: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """Separable Gaussian blur of (B, F, C, H, W) with one sigma (B,) per sample (0: unchanged),
    reflect-padded like cv2.GaussianBlur's default border (BORDER_REFLECT_101)."""
    batch, frames, channels, height, width = images.shape
    radius = max(1, int(math.ceil(3.0 * float(sigma.max()))))
    x = torch.arange(-radius, radius + 1, dtype=torch.float64, device=images.device)
    safe = torch.where(sigma > 0, sigma, torch.ones_like(sigma))
    kernel = torch.exp(-0.5 * (x[None, :] / safe[:, None]) ** 2)
    delta = (x == 0).double()[None, :].expand_as(kernel)
    kernel = torch.where((sigma > 0)[:, None], kernel, delta)
    kernel = (kernel / kernel.sum(dim=1, keepdim=True)).to(images.dtype)  # (B, taps)
    per_channel = kernel.repeat_interleave(frames * channels, dim=0)  # (B * F * C, taps)
    flat = images.reshape(1, batch * frames * channels, height, width)
    flat = F.pad(flat, (radius, radius, 0, 0), mode="reflect")
    flat = F.conv2d(flat, per_channel[:, None, None, :], groups=flat.shape[1])
    flat = F.pad(flat, (0, 0, radius, radius), mode="reflect")
    flat = F.conv2d(flat, per_channel[:, None, :, None], groups=flat.shape[1])
    return flat.reshape(batch, frames, channels, height, width)
