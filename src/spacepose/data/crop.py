"""Crop affines: one similarity transform from full-image pixels to crop pixels per triplet.

Convention (OpenCV's, which ``cv2.warpAffine`` uses too): the affine ``A`` (2, 3) float64 maps a
full-image point (u, v) to the crop point ``A @ [u, v, 1]``, pixel centres at integer coordinates
in both images. So ``cv2.warpAffine(image, A, (W, H), flags=cv2.INTER_LINEAR)`` samples the image
at ``A^-1 @ [x, y, 1]`` for each crop pixel (x, y), and keypoints move with ``image_to_crop``.

The crop region is centred on the spacecraft's box, its shorter side is
``margin * max(box w, box h)`` image px (times the scale jitter) and its aspect ratio is the
input's W / H, so the box always fits and the pixels stay square.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import torch
import torch.nn.functional as F

# Decode reductions OpenCV offers (cv2.IMREAD_REDUCED_COLOR_2/4/8), largest first.
_REDUCED_FLAGS = ((8, cv2.IMREAD_REDUCED_COLOR_8), (4, cv2.IMREAD_REDUCED_COLOR_4), (2, cv2.IMREAD_REDUCED_COLOR_2))


def crop_affine(
    box: np.ndarray,
    input_size: tuple[int, int],
    margin: float,
    scale: float = 1.0,
    shift: tuple[float, float] = (0.0, 0.0),
    rotation_deg: float = 0.0,
) -> np.ndarray:
    """The (2, 3) float64 affine, full-image px -> crop px, of the crop around ``box``.

    box: (xmin, ymin, xmax, ymax) image px; input_size: (H, W) crop px; margin: crop side over the
    box's larger side. Jitter (identity by default): ``scale`` multiplies the crop side (> 1 zooms
    out); ``shift`` moves the crop centre by (dx, dy) fractions of the side, in image axes;
    ``rotation_deg`` turns the view in-plane about the crop centre (positive: the content turns
    clockwise on screen, since image y points down). Raises ValueError on a non-finite or empty box.
    """
    box = np.asarray(box, dtype=np.float64).reshape(-1)
    if box.shape != (4,) or not np.all(np.isfinite(box)):
        raise ValueError(f"box must be 4 finite numbers (xmin, ymin, xmax, ymax), got {box}")
    width, height = box[2] - box[0], box[3] - box[1]
    side = margin * max(width, height) * scale
    if not side > 0:
        raise ValueError(f"box {box.tolist()} has no extent (margin {margin}, scale {scale}): cannot crop around it")
    out_h, out_w = input_size
    centre = np.array([0.5 * (box[0] + box[2]), 0.5 * (box[1] + box[3])]) + np.asarray(shift, dtype=np.float64) * side
    zoom = min(out_h, out_w) / side  # crop px per image px
    angle = math.radians(rotation_deg)
    linear = zoom * np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    crop_centre = np.array([(out_w - 1) / 2.0, (out_h - 1) / 2.0])
    return np.concatenate([linear, (crop_centre - linear @ centre)[:, None]], axis=1)


def invert_affine(affine: np.ndarray) -> np.ndarray:
    """The inverse (2, 3) affine: crop px -> full-image px."""
    affine = np.asarray(affine, dtype=np.float64)
    linear_inv = np.linalg.inv(affine[:, :2])
    return np.concatenate([linear_inv, (-linear_inv @ affine[:, 2])[:, None]], axis=1)


def image_to_crop(points: np.ndarray, affine: np.ndarray) -> np.ndarray:
    """(..., 2) full-image px -> (..., 2) crop px, float64 (NaN stays NaN)."""
    points = np.asarray(points, dtype=np.float64)
    affine = np.asarray(affine, dtype=np.float64)
    return points @ affine[:, :2].T + affine[:, 2]


def crop_to_image(points: np.ndarray, affine: np.ndarray) -> np.ndarray:
    """(..., 2) crop px -> (..., 2) full-image px, float64: maps predictions back exactly."""
    return image_to_crop(points, invert_affine(affine))


def crop_footprint(affines: list[np.ndarray], input_size: tuple[int, int], margin: int = 2) -> tuple[tuple[int, int], tuple[int, int]]:
    """The image window a bilinear warp of each crop reads: rows (y0, y1), columns (x0, x1).

    The union over ``affines`` (each full-image px -> crop px, crops of ``input_size`` (H, W)) of
    the image area under the crops' pixels, widened by ``margin`` px for the interpolation's
    neighbours; half-open integer ranges, not clipped to the image.
    """
    out_h, out_w = input_size
    corners = np.array([[-0.5, -0.5], [out_w - 0.5, -0.5], [-0.5, out_h - 0.5], [out_w - 0.5, out_h - 0.5]])
    points = np.concatenate([crop_to_image(corners, affine) for affine in affines])
    low = np.floor(points.min(axis=0)).astype(int) - margin
    high = np.ceil(points.max(axis=0)).astype(int) + margin + 1
    return (int(low[1]), int(high[1])), (int(low[0]), int(high[0]))


def offset_affine(affine: np.ndarray, offset: tuple[int, int]) -> np.ndarray:
    """The affine for a window of the image whose top-left pixel is full-image px ``offset`` (x0, y0)."""
    affine = np.asarray(affine, dtype=np.float64)
    shifted = affine.copy()
    shifted[:, 2] += affine[:, :2] @ np.asarray(offset, dtype=np.float64)
    return shifted


def crop_zoom(affine: np.ndarray) -> float:
    """Crop px per full-image px of a similarity affine (sqrt of |det| of its linear part)."""
    return float(math.sqrt(abs(np.linalg.det(np.asarray(affine, dtype=np.float64)[:, :2]))))


def decode_reduction(affine: np.ndarray, max_factor: int = 8) -> tuple[int, int]:
    """(factor r, cv2.imread flag) of the smallest decode that still has >= 1 px per crop px.

    A crop that shrinks the image by r or more loses nothing when the image is decoded at 1/r
    (OpenCV's reduced decode, which also averages, so the crop aliases less). Returns
    (1, cv2.IMREAD_COLOR) when no reduction applies.
    """
    zoom = crop_zoom(affine)
    for factor, flag in _REDUCED_FLAGS:
        if factor <= max_factor and zoom * factor <= 1.0:
            return factor, flag
    return 1, cv2.IMREAD_COLOR


def reduced_affine(affine: np.ndarray, factor: int) -> np.ndarray:
    """The affine for an image decoded at 1 / factor: reduced px -> crop px.

    Reduced pixel i covers full pixels factor * i .. factor * i + factor - 1, so its centre is at
    full px factor * i + (factor - 1) / 2 (both libjpeg's scaled decode and OpenCV's resize of
    other formats keep this).
    """
    affine = np.asarray(affine, dtype=np.float64)
    offset = (factor - 1) / 2.0
    to_full = np.array([[factor, 0.0, offset], [0.0, factor, offset], [0.0, 0.0, 1.0]])
    return affine @ to_full


def warp_to_crop(image: np.ndarray, affine: np.ndarray, input_size: tuple[int, int]) -> np.ndarray:
    """(H_img, W_img[, C]) image -> (H, W[, C]) crop, bilinear, zero (black space) outside the image."""
    out_h, out_w = input_size
    return cv2.warpAffine(
        image, np.asarray(affine, dtype=np.float64), (out_w, out_h),
        flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0,
    )


def warp_flow(
    flow: np.ndarray, valid: np.ndarray, affine: np.ndarray, input_size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Full-image flow of frame t -> the same flow in crop px.

    flow: (H_img, W_img, 2) float, displacement in image px of each pixel of frame t (u, v);
    valid: (H_img, W_img) bool. A point p moving to p + d moves in the crop from A p to
    A p + L d (L the affine's linear part), so the field is resampled at the crop grid and its
    vectors multiplied by L. Returns flow float32 (2, H, W) crop px and valid bool (H, W), True
    only where all four bilinear taps were valid (no interpolation across the silhouette).
    """
    affine = np.asarray(affine, dtype=np.float64)
    sampled = warp_to_crop(np.ascontiguousarray(flow, dtype=np.float32), affine, input_size)
    coverage = warp_to_crop(np.asarray(valid, dtype=np.float32), affine, input_size)
    vectors = sampled.reshape(-1, 2).astype(np.float64) @ affine[:, :2].T
    out_h, out_w = input_size
    crop_flow = vectors.reshape(out_h, out_w, 2).transpose(2, 0, 1).astype(np.float32)
    crop_valid = coverage > 1.0 - 1e-4
    crop_flow[:, ~crop_valid] = 0.0
    return np.ascontiguousarray(crop_flow), crop_valid


def crop_affine_batch(
    boxes: torch.Tensor,
    input_size: tuple[int, int],
    margin: float,
    scale: torch.Tensor,
    shift: torch.Tensor,
    rotation_deg: torch.Tensor,
) -> torch.Tensor:
    """``crop_affine`` for a batch: boxes (B, 4), scale (B,), shift (B, 2), rotation_deg (B,) ->
    (B, 2, 3) float64 affines (full-image px -> crop px), same arithmetic, on the boxes' device."""
    boxes = boxes.double()
    side = margin * torch.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]) * scale.double()
    out_h, out_w = input_size
    centre = 0.5 * (boxes[:, :2] + boxes[:, 2:]) + shift.double() * side[:, None]
    zoom = min(out_h, out_w) / side
    angle = torch.deg2rad(rotation_deg.double())
    cos, sin = torch.cos(angle) * zoom, torch.sin(angle) * zoom
    linear = torch.stack([torch.stack([cos, -sin], -1), torch.stack([sin, cos], -1)], -2)  # (B, 2, 2)
    crop_centre = torch.tensor([(out_w - 1) / 2.0, (out_h - 1) / 2.0], dtype=torch.float64, device=boxes.device)
    translation = crop_centre - (linear @ centre[:, :, None])[:, :, 0]
    return torch.cat([linear, translation[:, :, None]], dim=2)


def warp_batch(images: torch.Tensor, source_to_crop: torch.Tensor, input_size: tuple[int, int]) -> torch.Tensor:
    """Bilinear warp of a batch, zero outside: ``warp_to_crop`` on tensors, on their device.

    images: (B, C, H_src, W_src) float; source_to_crop: (B, 2, 3) affines, source px -> crop px
    (OpenCV pixel centres in both). Returns (B, C, H, W) float: each crop pixel samples the source
    at the inverse affine, as cv2.warpAffine does (grid_sample with align_corners=False puts pixel
    centres at the same places).
    """
    out_h, out_w = input_size
    src_h, src_w = images.shape[-2:]
    a = source_to_crop.double()
    linear_inv = torch.linalg.inv(a[:, :, :2])
    offset_inv = -(linear_inv @ a[:, :, 2:])[:, :, 0]
    ys, xs = torch.meshgrid(
        torch.arange(out_h, dtype=torch.float64, device=images.device),
        torch.arange(out_w, dtype=torch.float64, device=images.device), indexing="ij",
    )
    pixels = torch.stack([xs, ys], dim=-1).reshape(1, -1, 2)  # (1, H*W, 2)
    source = pixels @ linear_inv.transpose(1, 2) + offset_inv[:, None, :]  # (B, H*W, 2) source px
    size = torch.tensor([src_w, src_h], dtype=torch.float64, device=images.device)
    grid = ((2.0 * source + 1.0) / size - 1.0).reshape(-1, out_h, out_w, 2).to(images.dtype)
    return F.grid_sample(images, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
