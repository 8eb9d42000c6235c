"""Checkpoint contents as plain data: what ``torch.load(weights_only=True)`` reads back.

numpy scalars and arrays become Python numbers and tensors, paths strings, and numpy's RNG state
tuple a dict of a tensor and numbers, so that a checkpoint can hold a training run's whole state
and still open without unpickling arbitrary objects.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch


def plain_data(value: Any) -> Any:
    """``value`` with numpy scalars and arrays as Python numbers and tensors, paths as strings:
    what ``torch.load(weights_only=True)`` reads back."""
    if isinstance(value, dict):
        return {k: plain_data(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        converted = [plain_data(v) for v in value]
        return converted if isinstance(value, list) else tuple(converted)
    if isinstance(value, np.ndarray):
        return torch.from_numpy(value.copy())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value


def plain_rng_state(state: dict[str, Any]) -> dict[str, Any]:
    """An RNG-state dict with numpy's tuple state as plain data (``train.rng_state``'s layout)."""
    numpy_state = state.get("numpy")
    if isinstance(numpy_state, tuple):
        state = {**state, "numpy": numpy_state_as_plain_data(numpy_state)}
    return state


def numpy_state_as_plain_data(state: tuple) -> dict[str, Any]:
    """``np.random.get_state()``'s tuple as a dict of a tensor and numbers (``weights_only`` loads it)."""
    kind, keys, position, has_gauss, cached_gaussian = state
    return {"kind": str(kind), "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
            "position": int(position), "has_gauss": int(has_gauss), "cached_gaussian": float(cached_gaussian)}


def numpy_state_from_plain_data(saved: dict[str, Any]) -> tuple:
    """The inverse of ``numpy_state_as_plain_data``: the tuple ``np.random.set_state`` takes."""
    keys = saved["keys"].numpy().astype(np.uint32)
    return (saved["kind"], keys, saved["position"], saved["has_gauss"], saved["cached_gaussian"])
