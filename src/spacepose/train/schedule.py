"""The order of samples, the learning-rate schedule and the RNG states of a training run."""

from __future__ import annotations

import math
import random
from typing import Any, Iterator

import numpy as np
import torch
from torch.utils.data import Sampler

from spacepose.weights.plain import (
    numpy_state_as_plain_data,
    numpy_state_from_plain_data,
)

# Reproducible sampling that can restart mid-epoch


class EpochSampler(Sampler[int]):
    """A permutation of the dataset per epoch, seeded by (seed, epoch), sharded across ranks.

    Like DistributedSampler (padding by repetition so every rank gets the same count), plus
    ``start``: the number of this rank's samples already consumed in the epoch, so a resumed run
    continues at the same sample.
    """

    def __init__(self, size: int, seed: int, rank: int = 0, world_size: int = 1, shuffle: bool = True):
        self.size = size
        self.seed = seed
        self.rank = rank
        self.world_size = world_size
        self.shuffle = shuffle
        self.epoch = 0
        self.start = 0
        self.per_rank = math.ceil(size / world_size)

    def set_epoch(self, epoch: int, start: int = 0) -> None:
        self.epoch = epoch
        self.start = start

    def indices(self) -> list[int]:
        if self.shuffle:
            g = torch.Generator().manual_seed(self.seed * 100003 + self.epoch)
            order = torch.randperm(self.size, generator=g).tolist()
        else:
            order = list(range(self.size))
        total = self.per_rank * self.world_size
        order = (order * math.ceil(total / max(1, len(order))))[:total]
        return order[self.rank : total : self.world_size]

    def __iter__(self) -> Iterator[int]:
        return iter(self.indices()[self.start :])

    def __len__(self) -> int:
        return self.per_rank - self.start


# ----------------------------------------------------------------------------------------------
# Schedule and RNG state

BUDGET_TRAIN_SHARE = 0.97  # of train.max_minutes spent on optimiser steps; the rest validates and saves


def budget_progress(elapsed_s: float, budget_s: float) -> float:
    """Fraction of a time budget spent, in [0, 1]."""
    return min(1.0, max(0.0, elapsed_s / budget_s))


def lr_factor(step: int, total_steps: int, warmup_steps: int, min_ratio: float, progress: float | None = None) -> float:
    """Linear warm-up from ~0 to 1 over ``warmup_steps``, then cosine from 1 to ``min_ratio``.

    The cosine runs over the steps after warm-up, or over ``progress`` in [0, 1] when given (a
    run with a time budget anneals over its wall time, so it ends annealed whatever the pace).
    """
    if warmup_steps > 0 and step < warmup_steps:
        return (step + 1) / warmup_steps
    if progress is None:
        span = max(1, total_steps - warmup_steps)
        progress = min(1.0, (step - warmup_steps) / span)
    return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


def rng_state() -> dict[str, Any]:
    """Every RNG's state as tensors and plain data (checkpoints load with ``weights_only=True``)."""
    state = {"python": random.getstate(), "numpy": numpy_state_as_plain_data(np.random.get_state()),
             "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(numpy_state_from_plain_data(state["numpy"]))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)

