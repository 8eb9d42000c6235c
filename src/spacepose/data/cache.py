"""Training samples from memory: each triplet decoded once, augmented a batch at a time.

On small inputs (the cpu preset's 64x64 crops) decoding the three full frames of a triplet costs
far more than the network's step, so the per-sample loader starves training on a 2-core machine
(benchmarks/results/loader.md). With ``data.cache = true`` training instead:

1. decodes every frame of the split once (one worker call per sequence; only the window its
   triplets' context crops read, ``TripletDataset.read_frame_window``) and stores, for every
   triplet, its frames warped into a *context crop*: the crop window of ``TripletDataset``
   enlarged ``cache_context`` times around the same centre at the same pixels per image pixel
   (so a 64x64 crop keeps a 128x128 context at the default 2.0: room for the in-plane rotation,
   scale and shift jitter of augmentation);
2. draws each batch's augmentation on the CPU from a seeded ``torch.Generator`` and applies it on
   the training device: one affine per triplet (``crop.crop_affine_batch``, the same law as the
   per-sample path), a bilinear warp from the context crop (``crop.warp_batch``), the photometric
   chain (``augment.apply_photometric_batch``) and the heatmap targets (the codecs'
   ``encode_batch``);
3. returns batches with the keys, dtypes and meaning of ``TripletDataset``'s collated samples
   (images uint8, the full-image -> crop affine of the augmented crop, ...).

Differences from the per-sample path, by design: the crop is resampled twice (image -> context
crop -> crop), a slight extra blur that the blur augmentation spans anyway; corners of a rotated
or zoomed-out crop that fall outside the context are black (black space) instead of the image;
the flow of motion-aware models is computed on each augmented batch by the model itself.

Memory: triplets x frames x 3 x (context side)^2 bytes (frames = 3, or 1 in single-frame mode);
``cache_max_gb`` refuses a cache that would not fit (use the per-sample loader then). Under DDP
every process holds the whole cache (its shard changes every epoch).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterator

import numpy as np
import torch
import torch.utils.data

from spacepose.config import Config, ConfigError
from spacepose.data.augment import apply_photometric_batch
from spacepose.data.crop import (
    crop_affine,
    crop_affine_batch,
    offset_affine,
    warp_batch,
    warp_to_crop,
)
from spacepose.data.jitter import sample_crop_jitter_batch_for
from spacepose.data.samples import TripletDataset, frame_keypoints, frame_pose
from spacepose.heatmaps import build_codecs, triplet_targets


def context_size(cfg: Config) -> tuple[int, int]:
    """(H, W) of the context crops: the input size times ``data.cache_context``, rounded up to even."""
    factor = cfg.data.cache_context
    return tuple(2 * int(math.ceil(side * factor / 2.0)) for side in cfg.data.input_size)  # type: ignore[return-value]


def cache_bytes(num_triplets: int, frames: int, cfg: Config) -> int:
    """Bytes of image memory a cache of ``num_triplets`` triplets of ``frames`` frames takes."""
    height, width = context_size(cfg)
    return num_triplets * frames * 3 * height * width


class _SequenceContextCrops(torch.utils.data.Dataset):
    """Worker-side job of ``CachedTriplets.build``: item k decodes the frames of the k-th sequence
    holding triplets once and returns the context crops and labels of its triplets."""

    def __init__(self, samples: TripletDataset, size: tuple[int, int], margin: float, slots: tuple[int, ...]):
        self.samples = samples
        self.size = size
        self.margin = margin
        self.slots = slots
        by_sequence: dict[int, list[int]] = {}
        for index, triplet in enumerate(samples.triplets):
            by_sequence.setdefault(triplet.sequence_index, []).append(index)
        self.groups = list(by_sequence.items())

    def __len__(self) -> int:
        return len(self.groups)

    def __getitem__(self, k: int) -> dict[str, np.ndarray]:
        sequence_index, indices = self.groups[k]
        sequence = self.samples.sequences[sequence_index]
        dataset = self.samples.dataset
        rows = []
        for index in indices:
            triplet = self.samples.triplets[index]
            labels = [frame_keypoints(sequence.frames[i], dataset) for i in triplet.frames]
            box = self.samples.crop_box(triplet, sequence.frames[triplet.target], labels[triplet.target_slot][0])
            rows.append((triplet, labels, box, crop_affine(box, self.size, self.margin)))
        # Each frame decoded once, only the window its triplets' context crops read.
        users: dict[int, list[np.ndarray]] = {}
        for triplet, _, _, affine in rows:
            for slot in self.slots:
                users.setdefault(triplet.frames[slot], []).append(affine)
        decoded = {
            position: self.samples.read_frame_window(sequence.frames[position], affines, self.size)
            for position, affines in users.items()
        }
        images, affines, boxes, keypoints, visibility, same, poses, targets = [], [], [], [], [], [], [], []
        for triplet, labels, box, affine in rows:
            crops = []
            for slot in self.slots:
                window, offset = decoded[triplet.frames[slot]]
                crops.append(warp_to_crop(window, offset_affine(affine, offset), self.size)[..., ::-1].transpose(2, 0, 1))
            images.append(np.stack(crops))
            affines.append(affine)
            boxes.append(box)
            keypoints.append(np.stack([k for k, _ in labels]))
            visibility.append(np.stack([v for _, v in labels]))
            same.append([position == triplet.target for position in triplet.frames])
            poses.append(np.concatenate(frame_pose(sequence.frames[triplet.target])))
            targets.append(triplet.target)
        return {
            "indices": np.asarray(indices, dtype=np.int64),
            "images": np.ascontiguousarray(np.stack(images)),
            "context_affine": np.stack(affines),
            "boxes": np.stack(boxes),
            "keypoints": np.stack(keypoints),
            "visibility": np.stack(visibility),
            "same_as_target": np.asarray(same, dtype=bool),
            "pose": np.stack(poses),
            "sequence_index": np.full(len(indices), sequence_index, dtype=np.int64),
            "frame_index": np.asarray(targets, dtype=np.int64),
        }


@dataclass
class CachedTriplets:
    """The context crops and labels of every triplet of a ``TripletDataset``, in memory.

    T triplets, W frames in the window (``cfg.data.window``; 3 for the paper's t-g, t, t+g), F
    stored frames (W; 1 in single-frame mode, where every slot is frame t), N keypoints, context
    crops (Hc, Wc):

    images (T, F, 3, Hc, Wc) uint8 RGB; context_affine (T, 2, 3) float64, full image px -> context
    px; boxes (T, 4) float64, the crop box of frame t; keypoints (T, W, N, 2) float64 full-image px
    of the window's frames (NaN where unknown); visibility (T, W, N) bool; same_as_target (T, W)
    bool; q (T, 4), t (T, 3) float64 (NaN when unlabelled); sequence_index, frame_index (T,) int64.
    """

    cfg: Config
    images: torch.Tensor
    context_affine: torch.Tensor
    boxes: torch.Tensor
    keypoints: torch.Tensor
    visibility: torch.Tensor
    same_as_target: torch.Tensor
    q: torch.Tensor
    t: torch.Tensor
    sequence_index: torch.Tensor
    frame_index: torch.Tensor

    def __post_init__(self) -> None:
        # The heatmap codecs of the config, built once rather than per batch.
        self.codecs = build_codecs(self.cfg)

    def __len__(self) -> int:
        return int(self.images.shape[0])

    @classmethod
    def build(cls, samples: TripletDataset, workers: int = 0, progress: bool = False) -> "CachedTriplets":
        """Decode and crop every triplet of ``samples`` (its config, split and single-frame mode).

        Raises ConfigError, before decoding anything, when the crops would exceed
        ``data.cache_max_gb``.
        """
        from spacepose.progress import progress_bar

        cfg = samples.cfg
        window = len(cfg.data.window)
        slots = (cfg.data.target_slot,) if samples.single_frame else tuple(range(window))
        total = len(samples)
        needed = cache_bytes(total, len(slots), cfg)
        if needed > cfg.data.cache_max_gb * 2**30:
            raise ConfigError(
                f"data.cache: {total} triplets of split '{samples.split}' need {needed / 2**30:.1f} GiB of "
                f"context crops {context_size(cfg)}, above data.cache_max_gb = {cfg.data.cache_max_gb}; "
                "raise it, lower data.cache_context, or set data.cache=false"
            )
        size = context_size(cfg)
        # The context window: crop_affine's zoom is min(H, W) / (margin * box side), so scaling the
        # margin by the same factor as min(H, W) keeps the pixels per image pixel of the plain crop.
        margin = cfg.data.crop_margin * min(size) / min(cfg.data.input_size)
        job = _SequenceContextCrops(samples, size, margin, slots)
        n = cfg.num_keypoints
        images = torch.zeros((total, len(slots), 3) + size, dtype=torch.uint8)
        arrays = {
            "context_affine": np.zeros((total, 2, 3)), "boxes": np.zeros((total, 4)),
            "keypoints": np.zeros((total, window, n, 2)), "visibility": np.zeros((total, window, n), dtype=bool),
            "same_as_target": np.zeros((total, window), dtype=bool), "pose": np.zeros((total, 7)),
            "sequence_index": np.zeros(total, dtype=np.int64), "frame_index": np.zeros(total, dtype=np.int64),
        }
        loader = torch.utils.data.DataLoader(job, batch_size=None, shuffle=False, num_workers=workers)
        for item in progress_bar(loader, total=len(job), desc=f"caching {samples.split} crops", enabled=progress, leave=False):
            indices = np.asarray(item["indices"])
            images[indices] = torch.as_tensor(np.asarray(item["images"]))
            for key, array in arrays.items():
                array[indices] = np.asarray(item[key])
        return cls(
            cfg=cfg, images=images,
            context_affine=torch.from_numpy(arrays["context_affine"]), boxes=torch.from_numpy(arrays["boxes"]),
            keypoints=torch.from_numpy(arrays["keypoints"]), visibility=torch.from_numpy(arrays["visibility"]),
            same_as_target=torch.from_numpy(arrays["same_as_target"]),
            q=torch.from_numpy(arrays["pose"][:, :4].copy()), t=torch.from_numpy(arrays["pose"][:, 4:].copy()),
            sequence_index=torch.from_numpy(arrays["sequence_index"]),
            frame_index=torch.from_numpy(arrays["frame_index"]),
        )

    def batch(self, indices: torch.Tensor, generator: torch.Generator | None,
              device: torch.device = torch.device("cpu")) -> dict[str, torch.Tensor]:
        """The samples ``indices`` (B,), augmented with draws from ``generator`` (None: no
        augmentation, the plain crops), as a collated ``TripletDataset`` batch on ``device``."""
        cfg = self.cfg
        indices = torch.as_tensor(indices, dtype=torch.int64)
        count = int(indices.numel())
        augment = generator is not None and cfg.data.augment.enabled
        if augment:
            scale, shift, rotation = sample_crop_jitter_batch_for(count, cfg.data.augment, generator)
        else:
            scale = torch.ones(count, dtype=torch.float64)
            shift = torch.zeros(count, 2, dtype=torch.float64)
            rotation = torch.zeros(count, dtype=torch.float64)
        boxes = self.boxes[indices]
        affine = crop_affine_batch(boxes, tuple(cfg.data.input_size), cfg.data.crop_margin, scale, shift, rotation)
        context_affine = self.context_affine[indices]
        # context px -> crop px = (full -> crop) o (context -> full)
        to_full = _invert(context_affine)
        context_to_crop = _compose(affine, to_full)

        t = cfg.data.target_slot
        images = self.images[indices].to(device)  # (B, F, 3, Hc, Wc)
        frames = images.shape[1]
        flat = images.reshape((count * frames,) + images.shape[2:]).float() / 255.0
        per_frame = context_to_crop.repeat_interleave(frames, dim=0).to(device)
        size = tuple(cfg.data.input_size)
        crops = warp_batch(flat, per_frame, size).reshape((count, frames, 3) + size)
        if augment:
            same = self.same_as_target[indices][:, [t]] if frames == 1 else self.same_as_target[indices]
            crops = apply_photometric_batch(crops, same, cfg.data.augment, generator)
        crops = (crops * 255.0).round_().clamp_(0, 255).to(torch.uint8)
        if frames == 1:
            crops = crops.expand(count, len(cfg.data.window), *crops.shape[2:]).contiguous()

        keypoints_full = self.keypoints[indices]  # (B, F, N, 2)
        crop_keypoints = keypoints_full @ affine[:, None, :, :2].transpose(-1, -2) + affine[:, None, None, :, 2]
        visibility = self.visibility[indices]
        crop_keypoints, visibility = crop_keypoints.to(device), visibility.to(device)
        maps, weights = triplet_targets(self.codecs, cfg.data.heatmap.neighbour_target,
                                        crop_keypoints.unbind(1), visibility.unbind(1), batched=True,
                                        occluded=cfg.data.heatmap.occluded_targets, target_slot=t)
        heatmaps, weights = torch.stack(maps, dim=1), torch.stack(weights, dim=1)
        return {
            "images": crops,
            "heatmaps": heatmaps,
            "weights": weights,
            "affine": affine.to(device),
            "keypoints": crop_keypoints[:, t].float().to(device),
            "visibility": visibility[:, t].to(device),
            "q": self.q[indices].to(device),
            "t": self.t[indices].to(device),
            "sequence_index": self.sequence_index[indices].to(device),
            "frame_index": self.frame_index[indices].to(device),
            "sample_index": indices.to(device),
        }

    def batches(self, indices: list[int], batch_size: int, seed: int, first_batch: int = 0,
                device: torch.device = torch.device("cpu")) -> Iterator[dict[str, torch.Tensor]]:
        """Augmented batches of ``indices`` in order (the last partial batch dropped); batch b's
        draws come from a generator seeded by (seed, first_batch + b) alone, so a run resumed at
        batch ``first_batch`` of an epoch sees the same batches as an uninterrupted one."""
        for b in range(len(indices) // batch_size):
            generator = torch.Generator().manual_seed(int(seed) * 1_000_003 + first_batch + b)
            chunk = torch.as_tensor(indices[b * batch_size : (b + 1) * batch_size], dtype=torch.int64)
            yield self.batch(chunk, generator, device)


def _invert(affine: torch.Tensor) -> torch.Tensor:
    """(B, 2, 3) affines -> their inverses."""
    linear_inv = torch.linalg.inv(affine[:, :, :2])
    return torch.cat([linear_inv, -(linear_inv @ affine[:, :, 2:])], dim=2)


def _compose(outer: torch.Tensor, inner: torch.Tensor) -> torch.Tensor:
    """(B, 2, 3) affines: x -> outer(inner(x))."""
    linear = outer[:, :, :2] @ inner[:, :, :2]
    offset = outer[:, :, :2] @ inner[:, :, 2:] + outer[:, :, 2:]
    return torch.cat([linear, offset], dim=2)


class MaterializedSamples(torch.utils.data.Dataset):
    """Every sample of a dataset computed once and held as stacked tensors (validation sets:
    the exact samples of the per-sample path, without decoding them again each epoch)."""

    def __init__(self, samples: torch.utils.data.Dataset, workers: int = 0, batch_size: int = 64, progress: bool = False):
        from spacepose.progress import progress_bar

        loader = torch.utils.data.DataLoader(samples, batch_size=batch_size, shuffle=False, num_workers=workers)
        parts: dict[str, list[torch.Tensor]] = {}
        for batch in progress_bar(loader, desc="caching validation samples", enabled=progress, leave=False):
            for key, value in batch.items():
                parts.setdefault(key, []).append(value)
        self.tensors = {key: torch.cat(values) for key, values in parts.items()}
        self.length = len(samples)

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return {key: value[index] for key, value in self.tensors.items()}
