"""The frozen flow model's outputs per training target, computed once and reused every epoch.

``FlowCache`` stores them; ``fill_flow_cache`` computes the missing ones (each process a shard);
``cached_flow_for`` fetches a batch's fields and moves them into its augmented crops
(``warp_cached_flow``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch.utils.data import DataLoader

from spacepose.progress import progress_bar


class FlowCache:
    """The frozen flow model's output per training target, computed once on the un-augmented crop.

    Stored as float16 in a memory-mapped file ``flow_cache/flow.f16`` of shape (targets, K, 2, H, W)
    with a ``filled`` flag per target, so it survives resumes and is shared by the processes of a
    node. Under geometric augmentation the cached field is warped into the augmented crop
    (``warp_to``): the flow between two frames seen through the same affine S is
    ``f_aug(x) = L f_base(S^-1 x)`` with L the linear part of S.
    """

    def __init__(self, folder: Path, num_targets: int, input_size: tuple[int, int], neighbours: int = 2):
        folder.mkdir(parents=True, exist_ok=True)
        h, w = input_size
        shape = (num_targets, neighbours, 2, h, w)
        data_path, flag_path = folder / "flow.f16", folder / "filled.u8"
        mode = "r+" if data_path.exists() and flag_path.exists() else "w+"
        self.data = np.memmap(data_path, dtype=np.float16, mode=mode, shape=shape)
        self.filled = np.memmap(flag_path, dtype=np.uint8, mode=mode, shape=(num_targets,))

    def missing(self) -> np.ndarray:
        return np.flatnonzero(self.filled == 0)

    def store(self, indices: np.ndarray, flow: torch.Tensor) -> None:
        self.data[indices] = flow.detach().float().cpu().numpy().astype(np.float16)
        self.filled[indices] = 1

    def flush(self) -> None:
        self.data.flush()
        self.filled.flush()

    def fetch(self, indices: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(np.asarray(self.data[indices.numpy()], dtype=np.float32))


def warp_cached_flow(flow: torch.Tensor, base_affine: torch.Tensor, aug_affine: torch.Tensor) -> torch.Tensor:
    """Move flow fields from the base crop into the augmented crop of the same frames.

    flow: (B, K, 2, H, W) crop px of the base crop; base_affine, aug_affine: (B, 2, 3) full image
    -> crop px. Returns (B, K, 2, H, W) in the augmented crop (zero where the base crop saw nothing).
    """
    b, pairs, _, h, w = flow.shape
    def full(a: torch.Tensor) -> torch.Tensor:
        bottom = torch.tensor([0.0, 0.0, 1.0], dtype=a.dtype).expand(a.shape[0], 1, 3)
        return torch.cat([a, bottom], dim=1)

    rel = full(aug_affine.double()) @ torch.linalg.inv(full(base_affine.double()))  # base crop -> aug crop
    inv = torch.linalg.inv(rel)
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    grid = torch.stack([xs, ys, torch.ones_like(xs)], dim=-1).reshape(1, -1, 3)  # aug crop pixels
    src = (grid @ inv.transpose(1, 2))[..., :2]  # where each aug pixel was in the base crop
    # grid_sample with align_corners=True maps -1..1 onto pixel centres 0..W-1 (OpenCV convention).
    norm = torch.stack([src[..., 0] / (w - 1) * 2 - 1, src[..., 1] / (h - 1) * 2 - 1], dim=-1)
    norm = norm.reshape(b, h, w, 2).float()
    sampled = torch.nn.functional.grid_sample(
        flow.reshape(b, pairs * 2, h, w), norm, mode="bilinear", padding_mode="zeros", align_corners=True
    ).reshape(b, pairs, 2, h, w)
    linear = rel[:, :2, :2].float()  # vectors transform by the linear part of base -> aug
    return torch.einsum("bij,bpjhw->bpihw", linear, sampled)


def fill_flow_cache(
    cache: FlowCache, base_set: torch.utils.data.Dataset, compute_flow: Callable[[torch.Tensor], torch.Tensor],
    device: torch.device, batch_size: int, workers: int, rank: int = 0, world_size: int = 1, progress: bool = False,
) -> None:
    """Compute the flow of every target ``cache`` lacks, this rank's share of them (every
    world_size-th from ``rank``), on the un-augmented samples ``base_set`` (a ``TripletDataset``
    with ``train=False``). ``compute_flow``: uint8 (B, F, 3, H, W) -> float (B, K, 2, H, W)."""
    todo = cache.missing()[rank::world_size]
    if not len(todo):
        return
    subset = torch.utils.data.Subset(base_set, todo.tolist())
    loader = DataLoader(subset, batch_size=batch_size, num_workers=workers, shuffle=False)
    offset = 0
    for batch in progress_bar(loader, desc="flow cache", enabled=progress, leave=False):
        flow = compute_flow(batch["images"].to(device))
        n = flow.shape[0]
        cache.store(todo[offset : offset + n], flow)
        offset += n
    cache.flush()


def cached_flow_for(batch: dict[str, torch.Tensor], cache: FlowCache, base_set) -> torch.Tensor:
    """Cached flows (B, K, 2, H, W) for a batch of augmented samples (``sample_index``, ``affine``),
    warped from the base crops of ``base_set`` into the batch's crops."""
    indices = batch["sample_index"].cpu()
    flow = cache.fetch(indices)
    base_affine = torch.stack([torch.as_tensor(base_set.base_affine(int(i))) for i in indices])
    return warp_cached_flow(flow, base_affine, batch["affine"].cpu())
