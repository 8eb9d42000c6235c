"""Heatmap codecs: keypoints in crop pixels <-> one heatmap per keypoint.

Two codecs share one interface (mmpose 1.x style): ``encode`` draws the training targets of one
sample, ``decode`` reads keypoints back from maps of any batch shape (numpy or torch, any device).

Coordinates. Keypoints are in crop (model input) pixels, OpenCV convention (pixel centre at integer
coordinates). A heatmap at stride ``s`` covers the crop with pixel centres aligned
(docs/architecture.md)::

    x_hm = (x_in + 0.5) / s - 0.5          x_in = (x_hm + 0.5) * s - 0.5

so the crop's extent [-0.5, W - 0.5] is exactly the map's extent [-0.5, w - 0.5] when W = s * w.

Standard map (H_t, ViTPose/mmpose): an unnormalised Gaussian of standard deviation ``sigma``
(heatmap px), peak 1 at the sub-pixel keypoint (never rounded to a pixel), zero beyond 3 sigma.
A keypoint's weight is 1 when it is visible and its centre lies inside the map, else 0 (and its map
is all zero).

Motion-aware map (H_{t-g}, H_{t+g}; our law, since MTPose published none): the keypoint of frame t
drawn as an elliptical Gaussian whose major axis lies along the keypoint's displacement ``d`` from
frame t to the neighbour. With m = |d| in heatmap px::

    sigma_par  = min(sigma * (1 + elongation * m), sigma_max)     along d
    sigma_perp = sigma                                             across d

and the circular standard map, bit for bit, when m < motion_threshold. The support is the 3-sigma
ellipse (squared Mahalanobis distance <= 9). Constants come from ``HeatmapConfig``.

Decoding: "argmax" (the paper: the integer peak) or "dark" (DARK, Zhang et al. 2020: a second-order
Taylor step on the log of the Gaussian-smoothed map at the peak). Confidence is the raw peak value.
Decoding is vectorised over all leading dimensions and runs on the maps' device.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from spacepose.config import Config

# Gaussians are zero beyond this many standard deviations (Mahalanobis distance), as in ViTPose.
SUPPORT_SIGMAS = 3.0
DECODE_METHODS = ("argmax", "dark")


def input_to_heatmap(points: np.ndarray, stride: int) -> np.ndarray:
    """(..., 2) crop px -> (..., 2) heatmap px, float64 (pixel centres aligned)."""
    return (np.asarray(points, dtype=np.float64) + 0.5) / stride - 0.5


def heatmap_to_input(points: np.ndarray, stride: int) -> np.ndarray:
    """(..., 2) heatmap px -> (..., 2) crop px, float64; the inverse of ``input_to_heatmap``."""
    return (np.asarray(points, dtype=np.float64) + 0.5) * stride - 0.5


def gaussian_maps(
    centres: np.ndarray,
    sigma_major: np.ndarray,
    sigma_minor: np.ndarray,
    major_axis: np.ndarray,
    size: tuple[int, int],
) -> np.ndarray:
    """Unnormalised (elliptical) Gaussians on the pixel grid of a heatmap, one per centre.

    centres: (N, 2) heatmap px (x, y), sub-pixel, finite; sigma_major, sigma_minor: (N,) heatmap px,
    the standard deviations along and across ``major_axis`` (N, 2) unit vectors; size: (h, w).
    Returns float32 (N, h, w): exp(-q / 2) with q the squared Mahalanobis distance to the centre,
    so 1 at the centre, and 0 where q > SUPPORT_SIGMAS**2. With sigma_major == sigma_minor and axis
    (1, 0) the arithmetic is exactly that of the circular Gaussian, so both paths agree bit for bit.
    """
    h, w = size
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    axis = np.asarray(major_axis, dtype=np.float64).reshape(-1, 2)
    dx = np.arange(w, dtype=np.float64)[None, None, :] - centres[:, 0, None, None]  # (N, 1, w)
    dy = np.arange(h, dtype=np.float64)[None, :, None] - centres[:, 1, None, None]  # (N, h, 1)
    ax = axis[:, 0, None, None]
    ay = axis[:, 1, None, None]
    along = dx * ax + dy * ay
    across = dy * ax - dx * ay
    s_major = np.asarray(sigma_major, dtype=np.float64).reshape(-1, 1, 1)
    s_minor = np.asarray(sigma_minor, dtype=np.float64).reshape(-1, 1, 1)
    q = (along / s_major) ** 2 + (across / s_minor) ** 2
    support = q <= SUPPORT_SIGMAS**2
    maps = np.zeros(q.shape, dtype=np.float32)
    maps[support] = np.exp(-0.5 * q[support])  # exp only inside the support: ~3% of the map
    return maps


def gaussian_maps_torch(
    centres: torch.Tensor,
    sigma_major: torch.Tensor,
    sigma_minor: torch.Tensor,
    major_axis: torch.Tensor,
    size: tuple[int, int],
) -> torch.Tensor:
    """``gaussian_maps`` for torch tensors of any leading shape, on their device.

    centres: (..., 2) heatmap px; sigma_major, sigma_minor: (...) heatmap px; major_axis: (..., 2)
    unit vectors; size: (h, w). Returns float32 (..., h, w), computed in float64 like the numpy
    version (same values to float32 rounding), with the same 3-sigma support.
    """
    h, w = size
    device = centres.device
    c = centres.double()
    axis = major_axis.double()
    dx = torch.arange(w, dtype=torch.float64, device=device) - c[..., 0, None, None]  # (..., 1, w)
    dy = torch.arange(h, dtype=torch.float64, device=device)[:, None] - c[..., 1, None, None]  # (..., h, 1)
    ax, ay = axis[..., 0, None, None], axis[..., 1, None, None]
    along = dx * ax + dy * ay
    across = dy * ax - dx * ay
    q = (along / sigma_major.double()[..., None, None]) ** 2 + (across / sigma_minor.double()[..., None, None]) ** 2
    maps = torch.exp(-0.5 * q)
    return torch.where(q <= SUPPORT_SIGMAS**2, maps, torch.zeros_like(maps)).float()


def _check_keypoints(keypoints: np.ndarray, visibility: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    keypoints = np.asarray(keypoints, dtype=np.float64)
    visibility = np.asarray(visibility, dtype=bool)
    if keypoints.ndim != 2 or keypoints.shape[1] != 2:
        raise ValueError(f"keypoints must have shape (N, 2), got {keypoints.shape}")
    if visibility.shape != (keypoints.shape[0],):
        raise ValueError(f"visibility must have shape ({keypoints.shape[0]},), got {visibility.shape}")
    return keypoints, visibility


class HeatmapCodec:
    """The standard codec: circular Gaussians for H_t, and keypoint decoding for every map.

    input_size: (H, W) crop px, divisible by ``stride``; sigma: heatmap px; decode_method: "argmax"
    or "dark". ``heatmap_size`` is (H // stride, W // stride).
    """

    def __init__(self, input_size: tuple[int, int], stride: int = 4, sigma: float = 2.0, decode_method: str = "dark"):
        height, width = (int(v) for v in input_size)
        if stride < 1 or height % stride or width % stride:
            raise ValueError(f"input size {input_size} must be divisible by the heatmap stride {stride}")
        if not sigma > 0:
            raise ValueError(f"heatmap sigma must be > 0, got {sigma}")
        if decode_method not in DECODE_METHODS:
            raise ValueError(f"decode_method {decode_method!r}; expected one of {', '.join(DECODE_METHODS)}")
        self.input_size = (height, width)
        self.stride = int(stride)
        self.sigma = float(sigma)
        self.decode_method = decode_method
        self.heatmap_size = (height // stride, width // stride)
        # DARK smooths with the target's own sigma (mmpose: an 11-tap kernel for sigma 2).
        self.blur_sigma = self.sigma
        self.blur_radius = int(math.ceil(2.5 * self.blur_sigma))

    def weights(self, centres_hm: np.ndarray, visibility: np.ndarray) -> np.ndarray:
        """(N, 2) heatmap px, (N,) bool -> (N,) bool: visible, finite and centre inside the map."""
        h, w = self.heatmap_size
        x, y = centres_hm[:, 0], centres_hm[:, 1]
        with np.errstate(invalid="ignore"):
            inside = (x >= -0.5) & (x < w - 0.5) & (y >= -0.5) & (y < h - 0.5)
        return visibility & np.isfinite(centres_hm).all(axis=1) & inside

    def _draw(self, centres_hm: np.ndarray, keep: np.ndarray, sigma_major: np.ndarray, axis: np.ndarray) -> np.ndarray:
        """Maps (N, h, w) float32 with the kept keypoints drawn and the others all zero."""
        maps = np.zeros((centres_hm.shape[0],) + self.heatmap_size, dtype=np.float32)
        if keep.any():
            sigma_minor = np.full(int(keep.sum()), self.sigma)
            maps[keep] = gaussian_maps(centres_hm[keep], sigma_major[keep], sigma_minor, axis[keep], self.heatmap_size)
        return maps

    def encode(self, keypoints: np.ndarray, visibility: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Standard targets of one frame.

        keypoints: (N, 2) crop px (NaN allowed: not drawn); visibility: (N,) bool.
        Returns heatmaps float32 (N, h, w) and weights float32 (N,) in {0, 1}.
        """
        keypoints, visibility = _check_keypoints(keypoints, visibility)
        centres = input_to_heatmap(keypoints, self.stride)
        keep = self.weights(centres, visibility)
        n = keypoints.shape[0]
        axis = np.tile([1.0, 0.0], (n, 1))
        maps = self._draw(centres, keep, np.full(n, self.sigma), axis)
        return maps, keep.astype(np.float32)

    def weights_torch(self, centres_hm: torch.Tensor, visibility: torch.Tensor) -> torch.Tensor:
        """``weights`` for torch tensors (..., N, 2), (..., N) -> (..., N) bool."""
        h, w = self.heatmap_size
        x, y = centres_hm[..., 0], centres_hm[..., 1]
        inside = (x >= -0.5) & (x < w - 0.5) & (y >= -0.5) & (y < h - 0.5)  # False for NaN
        return visibility.bool() & inside

    def encode_batch(self, keypoints: torch.Tensor, visibility: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``encode`` over a batch, on the tensors' device (the cached-sample training path).

        keypoints: (B, N, 2) crop px (NaN allowed); visibility: (B, N) bool. Returns heatmaps float32
        (B, N, h, w) and weights float32 (B, N), equal to stacking ``encode`` per sample.
        """
        centres = (keypoints.double() + 0.5) / self.stride - 0.5
        keep = self.weights_torch(centres, visibility)
        sigma = torch.full(keep.shape, self.sigma, dtype=torch.float64, device=keypoints.device)
        axis = torch.zeros(keep.shape + (2,), dtype=torch.float64, device=keypoints.device)
        axis[..., 0] = 1.0
        maps = gaussian_maps_torch(torch.nan_to_num(centres), sigma, sigma, axis, self.heatmap_size)
        return maps * keep[..., None, None], keep.float()

    def decode(self, heatmaps: np.ndarray | torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        """Keypoints from maps of shape (..., N, h, w), numpy or torch (any dtype, any device).

        Returns keypoints float64 (..., N, 2) in crop px and confidence float64 (..., N), the raw
        peak value of each map. "argmax" gives integer heatmap pixels; "dark" adds the sub-pixel
        Taylor step (clipped to one heatmap pixel; skipped where the smoothed log-map is not
        concave at the peak, e.g. an all-zero map).
        """
        if isinstance(heatmaps, np.ndarray):
            heatmaps = np.ascontiguousarray(heatmaps)  # torch refuses negative strides
        maps = torch.as_tensor(heatmaps).detach()
        h, w = self.heatmap_size
        if maps.ndim < 2 or tuple(maps.shape[-2:]) != (h, w):
            raise ValueError(f"heatmaps must have shape (..., {h}, {w}), got {tuple(maps.shape)}")
        lead = tuple(maps.shape[:-2])
        flat = maps.reshape(-1, h, w).float()
        with torch.no_grad():
            peak, index = flat.reshape(flat.shape[0], -1).max(dim=1)
            iy = torch.div(index, w, rounding_mode="floor")
            ix = index - iy * w
            xy = torch.stack([ix, iy], dim=1).double()
            if self.decode_method == "dark" and flat.shape[0] > 0:
                xy = xy + dark_offsets(flat, ix, iy, self.blur_sigma, self.blur_radius)
        keypoints = heatmap_to_input(xy.cpu().numpy(), self.stride).reshape(lead + (2,))
        confidence = peak.double().cpu().numpy().reshape(lead)
        return keypoints, confidence


class MotionAwareHeatmapCodec(HeatmapCodec):
    """Motion-aware targets H_{t+-g}: frame t's keypoints as ellipses along their displacement.

    The law (module docstring): with m = |d| / stride (heatmap px),
    sigma_par = min(sigma * (1 + elongation * m), sigma_max) along d, sigma_perp = sigma across d,
    and the standard circular map when m < motion_threshold. Decoding is the standard codec's.
    """

    def __init__(
        self,
        input_size: tuple[int, int],
        stride: int = 4,
        sigma: float = 2.0,
        decode_method: str = "dark",
        elongation: float = 0.15,
        sigma_max: float = 6.0,
        motion_threshold: float = 1.0,
    ):
        super().__init__(input_size, stride, sigma, decode_method)
        if elongation < 0 or motion_threshold < 0:
            raise ValueError(f"elongation ({elongation}) and motion_threshold ({motion_threshold}) must be >= 0")
        if sigma_max < sigma:
            raise ValueError(f"sigma_max ({sigma_max}) must be >= sigma ({sigma})")
        self.elongation = float(elongation)
        self.sigma_max = float(sigma_max)
        self.motion_threshold = float(motion_threshold)

    def ellipse(self, displacement: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) displacement in crop px -> sigma along the major axis (N,) and the axis (N, 2).

        Keypoints moving less than ``motion_threshold`` heatmap px (or not finite) get the circular
        Gaussian: sigma and the axis (1, 0).
        """
        d_hm = np.asarray(displacement, dtype=np.float64).reshape(-1, 2) / self.stride
        m = np.linalg.norm(d_hm, axis=1)
        with np.errstate(invalid="ignore"):
            moving = np.isfinite(m) & (m >= self.motion_threshold) & (m > 0)
        safe_m = np.where(moving, m, 1.0)
        elongated = np.minimum(self.sigma * (1.0 + self.elongation * safe_m), self.sigma_max)
        sigma_major = np.where(moving, elongated, self.sigma)
        axis = np.where(moving[:, None], d_hm / safe_m[:, None], np.array([1.0, 0.0]))
        return sigma_major, axis

    def encode(
        self, keypoints: np.ndarray, visibility: np.ndarray, displacement: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Motion-aware targets of frame t towards one neighbour.

        keypoints: (N, 2) crop px of frame t; visibility: (N,) bool; displacement: (N, 2) crop px,
        neighbour keypoints minus frame-t keypoints. A keypoint with a non-finite displacement (no
        label in the neighbour) has weight 0: its motion, hence its target, is unknown.
        Returns heatmaps float32 (N, h, w) and weights float32 (N,).
        """
        keypoints, visibility = _check_keypoints(keypoints, visibility)
        displacement = np.asarray(displacement, dtype=np.float64)
        if displacement.shape != keypoints.shape:
            raise ValueError(f"displacement must have shape {keypoints.shape}, got {displacement.shape}")
        centres = input_to_heatmap(keypoints, self.stride)
        keep = self.weights(centres, visibility) & np.isfinite(displacement).all(axis=1)
        sigma_major, axis = self.ellipse(displacement)
        maps = self._draw(centres, keep, sigma_major, axis)
        return maps, keep.astype(np.float32)

    def encode_batch(  # type: ignore[override]
        self, keypoints: torch.Tensor, visibility: torch.Tensor, displacement: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``encode`` over a batch on the tensors' device: keypoints, displacement (B, N, 2) crop px,
        visibility (B, N) bool -> heatmaps float32 (B, N, h, w), weights float32 (B, N)."""
        centres = (keypoints.double() + 0.5) / self.stride - 0.5
        d_hm = displacement.double() / self.stride
        m = torch.linalg.vector_norm(d_hm, dim=-1)
        finite = torch.isfinite(d_hm).all(dim=-1)
        keep = self.weights_torch(centres, visibility) & finite
        moving = finite & (m >= self.motion_threshold) & (m > 0)
        safe_m = torch.where(moving, m, torch.ones_like(m))
        elongated = torch.clamp(self.sigma * (1.0 + self.elongation * safe_m), max=self.sigma_max)
        sigma_major = torch.where(moving, elongated, torch.full_like(m, self.sigma))
        unit_x = torch.zeros_like(d_hm)
        unit_x[..., 0] = 1.0
        axis = torch.where(moving[..., None], torch.nan_to_num(d_hm) / safe_m[..., None], unit_x)
        sigma_minor = torch.full_like(m, self.sigma)
        maps = gaussian_maps_torch(torch.nan_to_num(centres), sigma_major, sigma_minor, axis, self.heatmap_size)
        return maps * keep[..., None, None], keep.float()


def _gaussian_kernel(sigma: float, radius: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    x = torch.arange(-radius, radius + 1, dtype=dtype, device=device)
    kernel = torch.exp(-0.5 * (x / sigma) ** 2)
    return kernel / kernel.sum()


def dark_offsets(
    maps: torch.Tensor, ix: torch.Tensor, iy: torch.Tensor, blur_sigma: float, blur_radius: int
) -> torch.Tensor:
    """DARK sub-pixel offsets at the integer peaks of a stack of maps.

    maps: (M, h, w) float; ix, iy: (M,) int64 peak columns and rows. The map is smoothed by a
    Gaussian (sigma ``blur_sigma``, ``2 * blur_radius + 1`` taps), and
    offset = -Hessian^-1 @ gradient of its log at the peak (central differences). Only the
    (2r + 3)^2 patch around each peak is smoothed: the same numbers as blurring the whole map, at
    a fraction of the cost. Near the border, where the kernel would reach past the map and pull
    the smoothed peak inwards, the raw map is used (the log of a clean Gaussian is exactly
    quadratic); on the outermost pixels, where the stencil leaves the map, there is no step (as in
    mmpose). Returns (M, 2) float64 offsets (dx, dy) in heatmap px, within [-1, 1]; zero where
    the log-map is not concave at the peak.
    """
    h, w = maps.shape[-2:]
    m_count = maps.shape[0]
    half = blur_radius + 1
    padded = F.pad(maps, (half, half, half, half))
    steps = torch.arange(-half, half + 1, device=maps.device)
    rows = (iy + half)[:, None] + steps  # (M, P)
    cols = (ix + half)[:, None] + steps
    batch = torch.arange(m_count, device=maps.device)[:, None, None]
    patch = padded[batch, rows[:, :, None], cols[:, None, :]].double()  # (M, P, P)
    kernel = _gaussian_kernel(blur_sigma, blur_radius, torch.float64, maps.device)
    # Band matrix whose rows are the kernel placed at the stencil offsets -1, 0, +1.
    band = torch.zeros(3, 2 * half + 1, dtype=torch.float64, device=maps.device)
    for j in range(3):
        band[j, j : j + kernel.numel()] = kernel
    smooth = band @ patch @ band.T  # (M, 3, 3), [row, col]
    raw = patch[:, half - 1 : half + 2, half - 1 : half + 2]
    far_from_border = (ix >= half) & (ix <= w - 1 - half) & (iy >= half) & (iy <= h - 1 - half)
    values = torch.where(far_from_border[:, None, None], smooth, raw)
    log_map = torch.log(values.clamp_min(1e-10))
    dx = 0.5 * (log_map[:, 1, 2] - log_map[:, 1, 0])
    dy = 0.5 * (log_map[:, 2, 1] - log_map[:, 0, 1])
    dxx = log_map[:, 1, 2] - 2.0 * log_map[:, 1, 1] + log_map[:, 1, 0]
    dyy = log_map[:, 2, 1] - 2.0 * log_map[:, 1, 1] + log_map[:, 0, 1]
    dxy = 0.25 * (log_map[:, 2, 2] - log_map[:, 2, 0] - log_map[:, 0, 2] + log_map[:, 0, 0])
    det = dxx * dyy - dxy * dxy
    stencil_inside = (ix >= 1) & (ix <= w - 2) & (iy >= 1) & (iy <= h - 2)
    concave = stencil_inside & (dxx < 0) & (det > 1e-12)
    safe_det = torch.where(concave, det, torch.ones_like(det))
    off_x = -(dyy * dx - dxy * dy) / safe_det
    off_y = -(dxx * dy - dxy * dx) / safe_det
    offsets = torch.stack([off_x, off_y], dim=1).clamp(-1.0, 1.0)
    return torch.where(concave[:, None], offsets, torch.zeros_like(offsets))


def build_codecs(cfg: Config) -> tuple[HeatmapCodec, MotionAwareHeatmapCodec]:
    """(standard codec for H_t, motion-aware codec for H_{t+-g}) from ``cfg.data``."""
    hm = cfg.data.heatmap
    size = tuple(cfg.data.input_size)
    standard = HeatmapCodec(size, hm.stride, hm.sigma, hm.decode)
    motion = MotionAwareHeatmapCodec(
        size, hm.stride, hm.sigma, hm.decode, hm.elongation, hm.sigma_max, hm.motion_threshold
    )
    return standard, motion


def _labelled(keypoints):
    """(..., N, 2) numpy array or tensor -> (..., N) bool: the keypoints with a finite position."""
    if isinstance(keypoints, torch.Tensor):
        return torch.isfinite(keypoints).all(dim=-1)
    return np.isfinite(keypoints).all(axis=-1)


def triplet_targets(
    codecs: tuple[HeatmapCodec, MotionAwareHeatmapCodec],
    neighbour_target: str,
    keypoints: Sequence,
    visibility: Sequence,
    batched: bool = False,
    occluded: str = "ignore",
    target_slot: int = 1,
) -> tuple[list, list]:
    """The targets of a sample's window (or a batch of them), one per frame slot: H_t at
    ``target_slot`` and a map per neighbour (H_{t-g}, H_t, H_{t+g} for the paper's window).

    ``keypoints[s]``, ``visibility[s]``: crop px and visibility of slot s (the window's frames in
    time order), (N, 2) / (N,) numpy arrays, or (B, N, 2) / (B, N) tensors with ``batched``. H_t is
    the standard map of frame t; a neighbour's map follows ``cfg.data.heatmap.neighbour_target``:
    "motion_aware" draws t's keypoints as ellipses along their displacement to the neighbour,
    "neighbour" the neighbour's own plain map. Self-occluded keypoints (labelled, i.e. finite, but
    not visible) follow ``occluded`` (``cfg.data.heatmap.occluded_targets``): "ignore" gives them
    weight 0, "draw" draws them like visible ones, "empty" supervises an empty map (weight 1, no
    peak). Keypoints outside the heatmap get weight 0 always. Returns (maps per slot, weights per
    slot); the one policy of both the per-sample and the cached training paths.
    """
    slots = len(keypoints)
    drawn = list(visibility) if occluded == "ignore" else [_labelled(k) for k in keypoints]
    standard, motion = codecs
    encode_standard = standard.encode_batch if batched else standard.encode
    encode_motion = motion.encode_batch if batched else motion.encode
    t = target_slot
    maps, weights = [None] * slots, [None] * slots
    maps[t], weights[t] = encode_standard(keypoints[t], drawn[t])
    owner = [t] * slots  # whose keypoints each map draws
    for slot in (s for s in range(slots) if s != t):
        if neighbour_target == "motion_aware":
            maps[slot], weights[slot] = encode_motion(keypoints[t], drawn[t], keypoints[slot] - keypoints[t])
        else:
            maps[slot], weights[slot] = encode_standard(keypoints[slot], drawn[slot])
            owner[slot] = slot
    if occluded == "empty":
        maps = [_without_hidden(maps[slot], visibility[owner[slot]]) for slot in range(slots)]
    return maps, weights


def _without_hidden(maps, visibility):
    """Heatmaps (..., N, h, w) with the maps of the keypoints that are not visible set to zero."""
    if isinstance(maps, torch.Tensor):
        return maps * visibility.to(device=maps.device, dtype=maps.dtype)[..., None, None]
    return maps * np.asarray(visibility, dtype=maps.dtype)[..., None, None]
