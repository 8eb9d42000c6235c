"""A camera after the renderer: what a real sensor and lens add to a rendered frame.

``apply_camera(rgb, look, rng)`` takes the renderer's display image (uint8 RGB, gamma 2.2) and
returns what the camera of ``look`` (``appearance.CameraLook``) would have recorded, in the order a
camera applies it:

1. back to linear values (the renderer's gamma 2.2 undone);
2. optics: defocus (a disc kernel of radius ``defocus_px``), bloom (the linear excess over
   ``bloom_threshold`` spread by a wide Gaussian and added back) and glare (thin streaks through
   the brightest highlights, ``glare_rays`` of them), then vignetting (1 - v r^2, r = 1 at the
   corners);
3. the sensor: white balance (``colour_gains``), shot noise (variance ``shot_noise`` x value) and
   read noise (std ``read_noise``), drawn from ``rng`` (the caller gives every frame its own);
4. the display curve with the look's own gamma (through 16-bit linear levels), 8-bit quantisation
   and, when ``jpeg_quality`` > 0, a JPEG round trip at that quality.

The identity look returns the input unchanged. Labels are unaffected: nothing here moves a pixel.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from spacepose.data.jpeg import jpeg_round_trip
from spacepose.synthetic.appearance import CameraLook

RENDER_GAMMA = 2.2
# uint8 display value -> linear value, the renderer's curve undone (a table: a power per pixel costs
# ~10x more).
_TO_LINEAR = ((np.arange(256, dtype=np.float64) / 255.0) ** RENDER_GAMMA).astype(np.float32)
_DISPLAY_LEVELS = 65535  # linear values are quantised to 16 bits before the display table


@functools.lru_cache(maxsize=8)  # one gamma per sequence: made once, not per frame
def display_table(gamma: float) -> np.ndarray:
    """(65536,) uint8: a 16-bit linear value -> 8-bit display value with display gamma ``gamma``."""
    linear = np.arange(_DISPLAY_LEVELS + 1, dtype=np.float64) / _DISPLAY_LEVELS
    return np.clip(np.rint(linear ** (1.0 / gamma) * 255.0), 0, 255).astype(np.uint8)


def disc_kernel(radius: float) -> np.ndarray:
    """(2r+1, 2r+1) float32 normalised disc of radius ``radius`` px, its edge anti-aliased."""
    half = int(np.ceil(radius))
    y, x = np.mgrid[-half : half + 1, -half : half + 1]
    kernel = np.clip(radius + 0.5 - np.hypot(x, y), 0.0, 1.0).astype(np.float32)
    return kernel / kernel.sum()


@functools.lru_cache(maxsize=16)
def streak_kernel(length: int, angle: float) -> np.ndarray:
    """(length, length) float32 line through the centre at ``angle`` rad, fading away from it, of
    sum 3 (a streak carries three times the highlight's excess, spread along it)."""
    kernel = np.zeros((length, length), dtype=np.float32)
    c = length // 2
    dx, dy = np.cos(angle) * c, np.sin(angle) * c
    cv2.line(kernel, (int(round(c - dx)), int(round(c - dy))), (int(round(c + dx)), int(round(c + dy))), 1.0, 1, cv2.LINE_AA)
    kernel *= np.exp(-np.hypot(*np.mgrid[-c : c + 1, -c : c + 1]) / (0.3 * c)).astype(np.float32)
    return kernel / max(float(kernel.sum()), 1e-6) * 3.0


def _glare(linear: np.ndarray, look: CameraLook) -> np.ndarray:
    """Streaks through the highlights: the excess over the threshold smeared along ``glare_rays``
    directions by line kernels a quarter of the image's shorter side long."""
    excess = np.clip(linear.max(axis=2) - look.bloom_threshold, 0.0, None).astype(np.float32)
    if not excess.any():
        return np.zeros_like(linear)
    length = max(5, min(linear.shape[:2]) // 4) | 1
    streaks = np.zeros(excess.shape, dtype=np.float32)
    for k in range(look.glare_rays // 2):
        streaks += cv2.filter2D(excess, -1, streak_kernel(length, np.pi * k / (look.glare_rays // 2) + 0.3))
    return streaks[..., None] * np.ones(3, dtype=np.float32)


def _optics(linear: np.ndarray, look: CameraLook) -> np.ndarray:
    if look.defocus_px >= 0.25:
        linear = cv2.filter2D(linear, -1, disc_kernel(look.defocus_px), borderType=cv2.BORDER_REFLECT)
    if look.bloom > 0:
        excess = np.clip(linear - look.bloom_threshold, 0.0, None)
        sigma = 0.02 * max(linear.shape[:2])
        linear = linear + look.bloom * cv2.GaussianBlur(excess, (0, 0), sigma) * 4.0
    if look.glare:
        linear = linear + _glare(linear, look)
    if look.vignetting > 0:
        height, width = linear.shape[:2]
        x2 = (np.arange(width, dtype=np.float32) - 0.5 * (width - 1)) ** 2
        y2 = (np.arange(height, dtype=np.float32) - 0.5 * (height - 1)) ** 2
        r2 = (y2[:, None] + x2[None, :]) / (0.25 * (width**2 + height**2))
        linear = linear * (1.0 - look.vignetting * r2)[..., None]
    return linear


def _sensor(linear: np.ndarray, look: CameraLook, rng: np.random.Generator) -> np.ndarray:
    linear = linear * np.asarray(look.colour_gains, dtype=np.float32)
    if look.read_noise > 0 or look.shot_noise > 0:
        variance = look.read_noise**2 + look.shot_noise * np.clip(linear, 0.0, None)
        linear = linear + np.sqrt(variance) * rng.standard_normal(linear.shape, dtype=np.float32)
    return linear


def apply_camera(rgb: np.ndarray, look: CameraLook, rng: np.random.Generator) -> np.ndarray:
    """(H, W, 3) uint8 display RGB -> (H, W, 3) uint8 as the camera of ``look`` records it."""
    if look.is_identity():
        return rgb
    linear = _TO_LINEAR[rgb]
    linear = _sensor(_optics(linear, look), look, rng)
    levels = np.rint(np.clip(linear, 0.0, 1.0) * _DISPLAY_LEVELS).astype(np.uint16)
    out = display_table(look.gamma)[levels]
    if look.jpeg_quality > 0:
        out = jpeg_round_trip(out[..., ::-1], look.jpeg_quality)[..., ::-1]  # RGB through OpenCV's BGR
    return np.ascontiguousarray(out)
