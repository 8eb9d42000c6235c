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

Window ops (``apply_window_photometric``), for the gap between synthetic renders and real camera
images (the SPEC2021 winners' and SPNv2's augmentations), all off by default: texture/style
randomisation (a colour mixing matrix near identity and a smooth multiplicative shading field, a
cheap stand-in for SPNv2's style transfer) and a colour cast (per-channel gain) for the scene; a
sun flare (glare blob, halo, streaks) and vignetting for the optics; an optional per-frame gain
jitter and an exposure error in stops (``exposure_prob``, ``exposure_stops``: over-exposed
highlights saturate at full range, an under-exposed window sinks towards the sensor noise added
after it); then random erasing (Zhong et al.: one noise-filled rectangle, an occluder or a lost patch).
They follow the tone curve and precede the sensor noise. One draw per window: every op but
``frame_jitter`` applies the same parameters, pattern and, for erasing, the same rectangle in crop
coordinates and the same fill to each frame, so frames that are the same image stay identical and
the motion between frames stays what the flow estimator sees; ``frame_jitter`` deliberately breaks
brightness constancy (a measured variant) but still gives a frame that is the target the target's
gain. There is one implementation, in torch, shared by both paths; parameters come from a CPU
``torch.Generator`` (the per-sample path seeds one from its numpy Generator), and nothing is drawn
while every window op is off, so the other augmentations draw exactly what they drew before.

Colour ops (``data.augment.grayscale_prob``, ``chroma_blur_prob`` and ``chroma_blur_sigma``), the
last window ops, after erasing: what a sensor and its encoder do to colour. A window picked for
grayscale is seen in luma alone (BT.601 weights, all three channels equal), as by a monochrome
camera; a window picked for chroma blur keeps its luma exactly and has its chroma (RGB minus luma,
the span of Cb and Cr) blurred by one Gaussian, as 4:2:0 storage, demosaicing and JPEG's coarse
chroma quantisation smear colour and not brightness. Why: models trained on the generator's images
read colour edges; on the demo's seed-0 test split JPEG's chroma alone (its luma put back) cost
``zoo:cpu-single-frame`` 12.9 points of PCK@10 where its luma alone cost 0.2, and a grayscale camera
75 (``benchmarks/colour_reliance.py``, benchmarks/results/domain_shift.md).

Random convolution (``data.augment.randconv_prob``; Xu et al. 2021, "Robust and Generalizable
Visual Representation Learning via Random Convolutions"), the last window op, after the colour
ops: a picked window is filtered by one random 3 -> 3 channel convolution of size 1, 3, 5 or 7,
brought back to the window's own mean and spread per channel and blended with it at a random
weight. Surfaces change texture and colour response, the object's outline stays where it is: a
network trained on one renderer's shading learns to read shape. Off in every preset: in a start
trained 6,000 steps with half its windows filtered it cost 4-5 points of PCK@10 on a hard-lit look
and 1.6-1.8 in-domain against the same steps without, and gained nothing on another renderer's
soft light (benchmarks/results/domain_shift.md, "Random convolutions").

Compression (``data.augment.jpeg_prob``), last, after the sensor noise, as a camera's encoder comes
last: a window picked with that probability has each of its frames sent through OpenCV's JPEG
encoder and decoder (its default 4:2:0 chroma subsampling) at one quality shared by the window, an
integer uniform in [``jpeg_quality_min``, 95]. Identical frames stay identical (the codec is
deterministic). The round trip is on the crop, so its 8x8 blocks are 8 crop px, where footage's
are 8 image px: the same artefacts at the crop's scale, not the footage's (nearly the same for the
demo's data, whose crops of a median 70 image px become 64). Nothing is drawn while
``jpeg_prob`` is 0. Why it is there, and why it is off in every preset: JPEG alone is what costs
the domain-shift benchmark's models most of their loss through another camera, yet half the
windows compressed at 800 steps won back only 1-2 points of it and cost 0.4-1.6 points in-domain
(benchmarks/results/domain_shift.md, "Which camera effect costs what").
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
from spacepose.data.jpeg import jpeg_round_trip

# Standard-normal quantiles at the centres of 256 equal-probability bins, rescaled to unit
# variance: indexing them with uniform random bytes draws Gaussian noise ~10x faster than
# Generator.standard_normal (8 bits of noise is all an 8-bit image can hold).
_NORMAL_BINS = np.array([NormalDist().inv_cdf((k + 0.5) / 256.0) for k in range(256)])
_NORMAL_BINS /= _NORMAL_BINS.std()

JPEG_QUALITY_MAX = 95  # the compression's best quality drawn: at 95 the artefacts are below 8 bits' noise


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


def apply_photometric(
    images: list[np.ndarray], params: Photometric, rng: np.random.Generator, cfg: AugmentConfig | None = None
) -> list[np.ndarray]:
    """Augment the distinct frames of one triplet: a list of uint8 (H, W, 3) BGR crops -> new crops.

    Blur and tone curve are shared; then, with ``cfg`` and any of its window ops on, those ops
    (``apply_window_photometric``, one seed drawn from ``rng``); noise is drawn per image from
    ``rng`` in list order; last, with ``cfg.jpeg_prob`` > 0, the compression step (two draws).
    """
    if params.blur_sigma >= 0.1:
        images = [cv2.GaussianBlur(image, (0, 0), params.blur_sigma) for image in images]
    mean = float(np.mean([cv2.mean(image)[:3] for image in images])) / 255.0
    lut = tone_curve(params, mean)
    images = [cv2.LUT(image, lut) for image in images]
    if cfg is not None and window_photometric_enabled(cfg):
        images = _window_photometric_uint8(images, cfg, rng)
    images = [add_noise(image, params.noise_std, rng) for image in images]
    if cfg is not None and cfg.jpeg_prob > 0:
        picked, quality = rng.random() < cfg.jpeg_prob, jpeg_quality(float(rng.random()), cfg)
        if picked:
            images = [jpeg_round_trip(image, quality) for image in images]
    return images


def jpeg_quality(uniform: float, cfg: AugmentConfig) -> int:
    """The JPEG quality of a uniform draw in [0, 1): an integer uniform in [jpeg_quality_min, 95]."""
    low = int(cfg.jpeg_quality_min)
    return min(JPEG_QUALITY_MAX, low + int(uniform * (JPEG_QUALITY_MAX - low + 1)))


def _window_photometric_uint8(
    images: list[np.ndarray], cfg: AugmentConfig, rng: np.random.Generator
) -> list[np.ndarray]:
    """``apply_window_photometric`` on the distinct uint8 (H, W, 3) BGR crops of one window; the
    torch generator is seeded with one draw from ``rng``. Each crop is a distinct frame here, so
    none is marked as the target (repeated frames reuse their crop and stay identical)."""
    generator = torch.Generator().manual_seed(int(rng.integers(2**63)))
    rgb = np.stack(images)[..., ::-1].transpose(0, 3, 1, 2)  # the window ops' tints are RGB
    stack = torch.from_numpy(np.ascontiguousarray(rgb))[None].float() / 255.0
    same = torch.zeros((1, len(images)), dtype=torch.bool)
    out = apply_window_photometric(stack, same, cfg, generator)
    out = (out[0] * 255.0).round_().clamp_(0, 255).to(torch.uint8).permute(0, 2, 3, 1).numpy()
    return [np.ascontiguousarray(frame[..., ::-1]) for frame in out]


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
    repeated frame counts twice. The window ops (``apply_window_photometric``) follow the tone
    curve, before the noise; the compression step (``jpeg_prob``) follows the noise. Returns float
    (B, F, 3, H, W) in [0, 1] (quantised to 8 bits only in the windows that were compressed).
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
    out = apply_window_photometric(out, same_as_target, cfg, generator)
    noise = torch.randn(out.shape, generator=generator, dtype=out.dtype).to(device)
    target_noise = noise[:, frames // 2 : frames // 2 + 1].expand_as(noise)
    noise = torch.where(same_as_target.to(device).view(batch, frames, 1, 1, 1), target_noise, noise)
    out = (out + noise * noise_std.to(out.dtype).view(view)).clamp(0.0, 1.0)
    if cfg.jpeg_prob > 0:
        out = _jpeg_batch(out, cfg, generator)
    return out


def _jpeg_batch(images: torch.Tensor, cfg: AugmentConfig, generator: torch.Generator) -> torch.Tensor:
    """The compression step on (B, F, 3, H, W) float RGB in [0, 1]: each picked window's frames
    quantised to 8 bits and sent through ``jpeg_round_trip`` (on the CPU: OpenCV's codec) at the
    window's quality; the other windows unchanged."""
    draws = torch.rand((images.shape[0], 2), generator=generator, dtype=torch.float64)
    picked = torch.nonzero(draws[:, 0] < cfg.jpeg_prob).flatten().tolist()
    if not picked:
        return images
    out = images.clone()
    windows = (images[picked] * 255.0).round_().clamp_(0, 255).to(torch.uint8).cpu()
    for row, window in zip(picked, windows):
        quality = jpeg_quality(float(draws[row, 1]), cfg)
        frames = window.permute(0, 2, 3, 1).numpy()[..., ::-1]  # RGB -> OpenCV's BGR
        decoded = np.stack([jpeg_round_trip(np.ascontiguousarray(frame), quality)[..., ::-1] for frame in frames])
        out[row] = torch.from_numpy(np.ascontiguousarray(decoded)).permute(0, 3, 1, 2).to(out.device, out.dtype) / 255.0
    return out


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


# ----------------------------------------------------------------------------------------------
# Window ops: synthetic-to-real photometry, one torch implementation for both paths

_TEXTURE_CELLS = 4  # the shading field's grid: a few smooth blobs across the crop, no new edges


# The data.augment keys that switch a window op on (each op is off at 0), in the order they apply.
WINDOW_OP_KEYS = ("style_prob", "color_cast", "flare_prob", "vignetting", "frame_jitter", "exposure_prob",
                  "erase_prob", "grayscale_prob", "chroma_blur_prob", "randconv_prob")


def window_photometric_enabled(cfg: AugmentConfig) -> bool:
    """Whether any window op (style, colour cast, flare, vignetting, frame jitter, exposure,
    erasing, the colour ops: grayscale and chroma blur, random convolution) is on."""
    return any(getattr(cfg, key) > 0 for key in WINDOW_OP_KEYS)


class _Draws:
    """Uniform draws from a CPU ``torch.Generator`` (in float64, as the tone curve's), moved to
    the images' device and dtype: the same draws whatever the device."""

    def __init__(self, generator: torch.Generator, device: torch.device, dtype: torch.dtype):
        self.generator, self.device, self.dtype = generator, device, dtype

    def uniform(self, shape: tuple[int, ...], low: float = 0.0, high: float = 1.0) -> torch.Tensor:
        return (low + (high - low) * self.cpu(shape)).to(self.device, self.dtype)

    def cpu(self, shape: tuple[int, ...]) -> torch.Tensor:
        """Uniform in [0, 1), float64 on the CPU (for integer geometry computed there)."""
        return torch.rand(shape, generator=self.generator, dtype=torch.float64)


def apply_window_photometric(
    images: torch.Tensor, same_as_target: torch.Tensor, cfg: AugmentConfig, generator: torch.Generator
) -> torch.Tensor:
    """The window ops of ``cfg`` on a batch of windows, on the images' device.

    images: (B, F, 3, H, W) float RGB, nominally in [0, 1] (F frames of a window, the target at
    F // 2); same_as_target: (B, F) bool, frames that are the target itself: they get the target's
    ``frame_jitter`` gain too (every other op is shared by the window). The result is
    clamp((mix(x) * shading * cast + flare) * vignetting * jitter * exposure), then erased, then
    the colour ops, then the random convolution: style and colour cast (scene), flare and
    vignetting (optics), frame jitter and exposure (the shutter: the clamp is where a highlight
    saturates), erasing (an occluder in front of it all), grayscale and chroma blur (the sensor and
    encoder, which see the occluder too), and a random filter of the whole input (not a physical
    stage: a change of texture and colour response that leaves shapes in place). Draws from
    ``generator`` (CPU) only for the ops that are on, the colour ops and then the random
    convolution last, so turning them on leaves every other op's draws as they were. Returns
    ``images`` itself when every op is off, else a new float (B, F, 3, H, W) in [0, 1].
    """
    if not window_photometric_enabled(cfg):
        return images
    batch = images.shape[0]
    draw = _Draws(generator, images.device, images.dtype)
    # Shading, cast, flare and vignetting are a gain and an added light per window, (B, 1, 3|1,
    # H|1, W|1) at 1/F of the images' size: composed first and applied in one pass, a third of the
    # cost of applying them one at a time. The per-frame jitter gain follows in place.
    out, gain = images, torch.ones((), device=images.device, dtype=images.dtype)
    light = torch.zeros_like(gain)
    if cfg.style_prob > 0:
        out, gain = _style(images, cfg.style_prob, draw)
    if cfg.color_cast > 0:
        gain = gain * draw.uniform((batch, 1, 3, 1, 1), 1.0 - cfg.color_cast, 1.0 + cfg.color_cast)
    if cfg.flare_prob > 0:
        light = _flare(images.shape, cfg.flare_prob, cfg.flare_strength, draw)
    if cfg.vignetting > 0:
        vignette = _vignette(images.shape, cfg.vignetting, draw)[:, None, None]
        gain, light = gain * vignette, light * vignette
    out = torch.addcmul(light, out, gain)  # a new tensor, even when gain and light are neutral
    if cfg.frame_jitter > 0:
        out.mul_(_frame_jitter(same_as_target, cfg.frame_jitter, draw))
    if cfg.exposure_prob > 0:
        out.mul_(_exposure(batch, cfg.exposure_prob, cfg.exposure_stops, draw))
    out.clamp_(0.0, 1.0)  # the sensor's full range: an over-exposed highlight saturates here
    if cfg.erase_prob > 0:
        out = _erase(out, cfg.erase_prob, cfg.erase_max_area, draw)
    if cfg.grayscale_prob > 0 or cfg.chroma_blur_prob > 0:
        out = _colour_loss(out, cfg, draw)
    if cfg.randconv_prob > 0:
        out = _random_convolution(out, cfg.randconv_prob, draw)
    return out


# BT.601 (JPEG's YCbCr): luma weights; chroma is (B - Y) / 1.772 and (R - Y) / 1.402.
_LUMA = (0.299, 0.587, 0.114)


def _colour_loss(images: torch.Tensor, cfg: AugmentConfig, draw: _Draws) -> torch.Tensor:
    """The colour ops on (B, F, 3, H, W) RGB in [0, 1], one draw per window: with probability
    ``grayscale_prob`` the window is replaced by its BT.601 luma in all three channels (a
    monochrome camera); with probability ``chroma_blur_prob`` its chroma Cb, Cr is blurred by a
    Gaussian of sigma uniform in [0, ``chroma_blur_sigma``] crop px while its luma stays exact (4:2:0
    storage, demosaicing and JPEG blur colour, not brightness). Three uniforms per window whether
    picked or not. Returns a new tensor: the picked windows clamped to [0, 1] (a blurred chroma can
    leave the RGB cube), the others unchanged."""
    batch = images.shape[0]
    p = draw.uniform((batch, 3))  # grayscale picked, chroma blur picked, sigma
    weights = torch.tensor(_LUMA, device=images.device, dtype=images.dtype).view(1, 1, 3, 1, 1)
    luma = (images * weights).sum(dim=2, keepdim=True)  # (B, F, 1, H, W)
    chroma = images - luma  # RGB minus luma: zero for a grey pixel, the same subspace as Cb, Cr
    sigma = torch.where(p[:, 1] < cfg.chroma_blur_prob, p[:, 2] * cfg.chroma_blur_sigma, torch.zeros_like(p[:, 2]))
    sigma = torch.where(sigma >= 0.1, sigma, torch.zeros_like(sigma))
    if bool((sigma > 0).any()):
        chroma = _blur_batch(chroma, sigma.to(torch.float64))
    gray = p[:, 0] < cfg.grayscale_prob
    recoloured = (luma + chroma * (~gray).to(images.dtype).view(batch, 1, 1, 1, 1)).clamp_(0.0, 1.0)
    # Windows neither op picked stay bit-exact (luma + chroma rounds in the last bit).
    return torch.where((gray | (sigma > 0)).view(batch, 1, 1, 1, 1), recoloured, images)


RANDCONV_KERNEL_SIZES = (1, 3, 5, 7)  # RandConv's (Xu et al. 2021): from a colour remap to a 7 x 7 texture filter


def _random_convolution(images: torch.Tensor, prob: float, draw: _Draws) -> torch.Tensor:
    """RandConv's mixing variant on (B, F, 3, H, W) RGB in [0, 1], one draw per window.

    With probability ``prob`` a window is filtered by one random convolution, 3 -> 3 channels, of
    a size k drawn from ``RANDCONV_KERNEL_SIZES`` (weights normal with variance 1 / (3 k^2), He's
    for 3 k^2 inputs; no bias; reflect padding), each output channel shifted and scaled to the mean
    and standard deviation of the same input channel over the window (so the filtered image keeps
    the window's brightness and contrast), then blended with the window, alpha x + (1 - alpha)
    filtered, alpha uniform in [0, 1], and clamped to [0, 1]. The same filter and blend serve every
    frame of the window: frames that are the same image stay identical and the motion between
    frames is kept. Draws per window whether picked or not: three uniforms and 3 x 3 x 7 x 7
    normals (a smaller kernel is the centre of the 7 x 7 one). Returns ``images`` itself when no
    window is picked, else a new tensor (the windows not picked unchanged)."""
    batch, frames, channels, height, width = images.shape
    p = draw.cpu((batch, 3))  # picked, kernel size, blend
    largest = max(RANDCONV_KERNEL_SIZES)
    normals = torch.randn((batch, channels, channels, largest, largest), generator=draw.generator, dtype=torch.float64)
    picked = torch.nonzero(p[:, 0] < prob).flatten()
    if picked.numel() == 0:
        return images
    sizes = [RANDCONV_KERNEL_SIZES[min(int(u * len(RANDCONV_KERNEL_SIZES)), len(RANDCONV_KERNEL_SIZES) - 1)]
             for u in p[picked, 1].tolist()]
    out = images.clone()
    # One window at a time, at its own kernel size: small tensors that stay in cache and kernels no
    # larger than drawn; one grouped pass with every kernel padded to 7 x 7 and batched statistics
    # took 2.7x as long on one core, measured back to back.
    for index, k in zip(picked.tolist(), sizes):
        window = images[index]  # (F, 3, H, W): the frames are the convolution's batch
        lo, hi = largest // 2 - k // 2, largest // 2 + k // 2 + 1
        kernel = (normals[index, :, :, lo:hi, lo:hi] / math.sqrt(3.0 * k * k)).to(images.device, images.dtype)
        filtered = F.conv2d(F.pad(window, (k // 2,) * 4, mode="reflect") if k > 1 else window, kernel)
        # (filtered - its mean) / its std * the window's std + the window's mean, per channel over
        # the window's frames and pixels, blended: one affine map of each, folded into one pass.
        window_std, window_mean = _channel_std_mean(window)
        filtered_std, filtered_mean = _channel_std_mean(filtered)
        alpha = float(p[index, 2])
        scale = (1.0 - alpha) * window_std / filtered_std.clamp_min(1e-6)
        shift = (1.0 - alpha) * window_mean - scale * filtered_mean
        out[index] = torch.addcmul(alpha * window + shift, filtered, scale).clamp_(0.0, 1.0)
    return out


def _channel_std_mean(frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(standard deviation, mean), each (1, C, 1, 1) in ``frames``' dtype, of each channel of
    (F, C, H, W) over its frames and pixels; from float64 sums of x and x^2 (one pass each, where
    ``torch.std_mean`` over these dimensions is ~8x slower on the CPU), Bessel-corrected."""
    count = frames.numel() // frames.shape[1]
    total = frames.sum(dim=(0, 2, 3), dtype=torch.float64)
    squares = (frames * frames).sum(dim=(0, 2, 3), dtype=torch.float64)
    mean = total / count
    variance = ((squares - total * mean) / max(count - 1, 1)).clamp_min(0.0)
    shape = (1, frames.shape[1], 1, 1)
    return variance.sqrt().to(frames.dtype).view(shape), mean.to(frames.dtype).view(shape)


def _exposure(batch: int, probability: float, stops: float, draw: _Draws) -> torch.Tensor:
    """Exposure gains (B, 1, 1, 1, 1): with ``probability`` 2**u, u uniform in [-``stops``,
    ``stops``] (equal odds of over- and under-exposure, by factors of up to 2**stops), else 1.
    Two uniforms per window whether picked or not."""
    p = draw.uniform((batch, 2))
    gain = torch.where(p[:, 0] < probability, torch.exp2((2.0 * p[:, 1] - 1.0) * stops), torch.ones_like(p[:, 1]))
    return gain.view(batch, 1, 1, 1, 1)


def _frame_jitter(same_as_target: torch.Tensor, spread: float, draw: _Draws) -> torch.Tensor:
    """Per-frame gains (B, F, 1, 1, 1), each uniform in [1 - ``spread``, 1 + ``spread``]; a frame
    that is the target (``same_as_target``) gets the target's (F // 2), so it stays identical."""
    batch, frames = same_as_target.shape
    jitter = draw.uniform((batch, frames), 1.0 - spread, 1.0 + spread)
    target = jitter[:, frames // 2 : frames // 2 + 1].expand_as(jitter)
    jitter = torch.where(same_as_target.to(draw.device), target, jitter)
    return jitter.view(batch, frames, 1, 1, 1)


def _chosen(batch: int, prob: float, draw: _Draws) -> torch.Tensor:
    """(B,) bool on the images' device: the samples a probability-``prob`` op picks."""
    return draw.uniform((batch,)) < prob


def _gauss(x: torch.Tensor) -> torch.Tensor:
    """exp(-x^2 / 2), arguments clamped at -50 so that no result is a denormal float (x86
    computes on those ~100x slower; exp(-50) is far below an 8-bit step anyway)."""
    return torch.exp((-0.5 * x * x).clamp_min(-50.0))


def _style(images: torch.Tensor, prob: float, draw: _Draws) -> tuple[torch.Tensor, torch.Tensor]:
    """Texture/style randomisation with probability ``prob`` per window: a colour mixing matrix
    (identity plus off-diagonals uniform in [-0.3, 0.3], rows summed to 1 so a grey stays the same
    grey) and a multiplicative shading field 1 + a n (a uniform in [0, 0.3], n bicubic-smooth noise
    in [-1, 1]): surfaces change colour and shading, edges stay where they are. Returns (the
    mixed images, or ``images`` when none is picked; the shading (B, 1, 1, H, W), or a scalar 1)."""
    batch, _, _, height, width = images.shape
    picked = _chosen(batch, prob, draw)
    off = draw.uniform((batch, 3, 3), -0.3, 0.3)
    amplitude = draw.uniform((batch, 1, 1, 1), 0.0, 0.3)
    coarse = draw.uniform((batch, 1, _TEXTURE_CELLS, _TEXTURE_CELLS), -1.0, 1.0)
    if not bool(picked.any()):
        return images, torch.ones((), device=images.device, dtype=images.dtype)
    # Samples not picked get the identity matrix and a flat field: x * 1 + y * 0 + z * 0 is x
    # exactly, so one batched product serves all (cheaper than gathering the picked ones).
    eye = torch.eye(3, device=images.device, dtype=images.dtype)
    mix = eye + off * (1.0 - eye)
    mix = mix / mix.sum(dim=2, keepdim=True)  # off-diagonals >= -0.6 per row: sums stay > 0
    mix = torch.where(picked[:, None, None], mix, eye)
    # Separable bicubic upsampling of the coarse grid, as two small matrix products.
    rows, cols = _upsampling(height, _TEXTURE_CELLS, draw), _upsampling(width, _TEXTURE_CELLS, draw)
    field = (rows @ coarse @ cols.T).clamp_(-1.0, 1.0)  # (B, 1, H, W)
    shading = 1.0 + (amplitude * picked.view(batch, 1, 1, 1)) * field
    mixed = (mix[:, None] @ images.flatten(3)).view(images.shape)  # (B, 1, 3, 3) @ (B, F, 3, H W)
    return mixed, shading[:, None]


def _upsampling(size: int, cells: int, draw: _Draws) -> torch.Tensor:
    """(size, cells): bicubic interpolation (half-pixel centres) of ``cells`` values to ``size``."""
    basis = torch.eye(cells, device=draw.device, dtype=draw.dtype).view(cells, 1, cells, 1)
    return F.interpolate(basis, size=(size, 1), mode="bicubic", align_corners=False)[:, 0, :, 0].T


def _grid(height: int, width: int, device: torch.device, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel-centre coordinates (y (H, 1), x (1, W)) in crop px."""
    y = torch.arange(height, device=device, dtype=dtype)[:, None] + 0.5
    x = torch.arange(width, device=device, dtype=dtype)[None, :] + 0.5
    return y, x


def _flare(shape: torch.Size, prob: float, strength: float, draw: _Draws) -> torch.Tensor:
    """The added light (B, 1, 3, H, W) RGB of a sun flare, with probability ``prob`` per window
    (0 elsewhere; a scalar 0 when none is picked), at a uniform position in the crop: a Gaussian
    core of radius uniform in 5-30 % of the crop side s = min(H, W), a halo ring at 1.5-3 radii,
    and 4-6 thin streaks (lines through the centre, evenly spaced, random orientation) fading over
    ~4 radii; peak uniform in [0.3, 1] x ``strength`` (fraction of full range), tinted from white
    to warm (R 1, G 0.85, B 0.6)."""
    batch, _, _, height, width = shape
    picked = torch.nonzero(_chosen(batch, prob, draw)).squeeze(1)
    params = draw.uniform((batch, 8))  # centre x, y, radius, peak, warmth, halo, angle, lines
    if picked.numel() == 0:
        return torch.zeros((), device=draw.device, dtype=draw.dtype)
    # Drawn for every sample (the same draws whoever is picked), computed for the picked ones.
    p = params[picked][:, :, None, None]  # (k, 8, 1, 1)
    side = float(min(height, width))
    y, x = _grid(height, width, draw.device, draw.dtype)
    dx, dy = x - p[:, 0] * width, y - p[:, 1] * height  # (k, H, W)
    radius = (0.05 + 0.25 * p[:, 2]) * side
    distance = torch.sqrt(dx * dx + dy * dy)
    core = _gauss(distance / radius)
    halo = 0.3 * _gauss((distance - (1.5 + 1.5 * p[:, 5]) * radius) / (0.25 * radius))
    # The n lines through the centre point every pi / n from the angle: a pixel's distance across
    # the nearest is distance * sin(its angle to it), one pass whatever n.
    spacing = math.pi / (4.0 + (3.0 * p[:, 7]).floor().clamp(max=2.0))  # n = 4, 5 or 6
    offset = torch.remainder(torch.atan2(dy, dx) - math.pi * p[:, 6], spacing)
    across = distance * torch.sin(torch.minimum(offset, spacing - offset))
    streak = 0.5 * _gauss(across / max(0.6, 0.008 * side)) * torch.exp(-distance / (4.0 * radius))
    pattern = (core + halo + streak).clamp_(max=1.0) * ((0.3 + 0.7 * p[:, 3]) * strength)
    warmth = p[:, 4]
    tint = torch.stack([torch.ones_like(warmth), 1.0 - 0.15 * warmth, 1.0 - 0.4 * warmth], dim=1)  # (k, 3, 1, 1)
    light = torch.zeros((batch, 1, 3, height, width), device=draw.device, dtype=draw.dtype)
    light[picked] = (pattern[:, None] * tint)[:, None]
    return light


def _vignette(shape: torch.Size, strength: float, draw: _Draws) -> torch.Tensor:
    """Radial darkening (B, H, W) = 1 - v' r^2, v' uniform in [0, ``strength``], r the distance
    from a centre offset by up to 0.3 of the side from the crop's (each axis), over the distance to
    the farthest crop corner: 1 at the centre, 1 - v' at that corner, never below 1 - v'."""
    batch, _, _, height, width = shape
    amount = draw.uniform((batch, 1, 1), 0.0, strength)
    offset = draw.uniform((batch, 2), -0.3, 0.3)
    y, x = _grid(height, width, draw.device, draw.dtype)
    cx = (0.5 + offset[:, 0]) * width
    cy = (0.5 + offset[:, 1]) * height
    corner2 = torch.maximum(cx, width - cx) ** 2 + torch.maximum(cy, height - cy) ** 2
    r2 = ((x - cx[:, None, None]) ** 2 + (y - cy[:, None, None]) ** 2) / corner2[:, None, None]
    return 1.0 - amount * r2


def _erase(images: torch.Tensor, prob: float, max_area: float, draw: _Draws) -> torch.Tensor:
    """Random erasing with probability ``prob`` per window: one rectangle of area uniform in
    [0.02, ``max_area``] of the crop and aspect ratio (h / w) log-uniform in [1/3, 3] (a side
    longer than the crop's is cut to it), uniform position, filled with uniform noise in [0, 1];
    the same rectangle and fill in every frame (crop coordinates). Heatmap targets are unchanged."""
    batch, _, channels, height, width = images.shape
    p = draw.cpu((batch, 5))  # picked, area, log-ratio, y, x: integer geometry on the CPU
    if not bool((p[:, 0] < prob).any()):
        return images
    area = (0.02 + (max_area - 0.02) * p[:, 1]) * height * width
    ratio = torch.exp(math.log(3.0) * (2.0 * p[:, 2] - 1.0))
    h = torch.sqrt(area * ratio).round().clamp(1, height) * (p[:, 0] < prob)  # 0: not erased
    w = torch.sqrt(area / ratio).round().clamp(1, width)
    y0 = (p[:, 3] * (height - h + 1)).floor().clamp(max=height - h)
    x0 = (p[:, 4] * (width - w + 1)).floor().clamp(max=width - w)
    # Whole pixel coordinates, exact in float32; the masks are built where the images are.
    y, x = _grid(height, width, images.device, torch.float32)
    box = [t.to(images.device, torch.float32)[:, None, None] for t in (y0, x0, y0 + h, x0 + w)]
    inside = ((y >= box[0]) & (x >= box[1]) & (y < box[2]) & (x < box[3]))[:, None]  # (B, 1, H, W)
    # Noise only for the rectangles' pixels (a CPU generator draws ~100 M/s: a full crop per
    # sample cost more than all other ops together), scattered into them in order.
    values = torch.rand(int((h * w).sum()) * channels, generator=draw.generator, dtype=torch.float32)
    fill = torch.zeros((batch, channels, height, width), device=images.device, dtype=images.dtype)
    fill.masked_scatter_(inside, values.to(images.device, images.dtype))
    # x * keep + fill: x outside the rectangles, exactly, and the fill inside (x is finite).
    return torch.addcmul(fill[:, None], images, (~inside).to(images.dtype)[:, None])
