"""Checkpoint files: atomic saving, clear loading errors, the config they carry.

A checkpoint is a ``torch.save`` dict with at least ``model`` (a state dict without any
DistributedDataParallel ``module.`` prefix) and ``config`` (``config_to_dict`` output). Training
checkpoints add ``optimizer``, ``scheduler``, ``scaler``, ``rng``, ``epoch``, ``step``,
``batch_in_epoch`` and ``metrics``.

Writes go to a temporary file in the same folder, are flushed to disk, then renamed over the
target, so a crash mid-write leaves the previous checkpoint intact.

Checkpoints hold tensors and plain data only (RNG states as tensors, the config as a dict), and
every read uses ``torch.load(weights_only=True)``: a file from a colleague or a download cannot run
code when it is opened; one that tries is refused with a CheckpointError naming it. Checkpoints
written before this rule (numpy RNG states inside) are refused the same way; ``spacepose
upgrade-checkpoint OLD NEW`` converts one that you trust, once (it unpickles the old file).
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import torch

from spacepose.atomic import atomic_output
from spacepose.config import Config, ConfigError, config_from_dict, config_to_dict, load_config
from spacepose.weights import ZooWeights, parse_weights
from spacepose.weights.plain import plain_data, plain_rng_state


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable or lacks what is needed; the message names it."""


def atomic_torch_save(obj: Any, path: Path) -> None:
    """``torch.save`` to ``path`` atomically (spacepose.atomic)."""
    with atomic_output(path) as tmp:
        with open(tmp, "wb") as handle:
            torch.save(obj, handle)


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Save a checkpoint dict atomically; it must hold ``model`` and ``config``."""
    missing = [k for k in ("model", "config") if k not in state]
    if missing:
        raise ValueError(f"checkpoint state lacks {missing}")
    atomic_torch_save(plain_data(state), path)


def load_checkpoint(path: Path | str, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint dict; CheckpointError names the file when it is missing or corrupt.

    ``path`` may be a run folder (its best.pt, else last.pt) or ``zoo:NAME``, an entry of
    spacepose's model zoo (``spacepose.zoo``: model and config, checksum verified).
    """
    from spacepose.weights import zoo

    source = parse_weights(path)
    if isinstance(source, ZooWeights):
        return zoo.read_zoo_model(source.name)
    path = Path(path)
    if path.is_dir():
        for name in ("best.pt", "last.pt"):
            if (path / name).exists():
                path = path / name
                break
        else:
            raise CheckpointError(f"{path}: a run folder without best.pt or last.pt")
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:  # what weights_only=True raises for anything but plain data
        raise CheckpointError(
            f"checkpoint {path} holds objects other than tensors and plain data, so it was not opened "
            f"(it could run code; torch.load with weights_only=True said: {str(exc).splitlines()[0]}). "
            "If it is an older spacepose checkpoint that you trust, convert it once with "
            f"`spacepose upgrade-checkpoint {path} NEW.pt`"
        ) from None
    except Exception as exc:  # torch raises many types for truncated or foreign files
        raise CheckpointError(f"checkpoint {path} cannot be read ({type(exc).__name__}: {exc})") from None
    if not isinstance(state, dict) or "model" not in state or "config" not in state:
        raise CheckpointError(f"{path}: not a spacepose checkpoint (expected a dict with 'model' and 'config')")
    return state


def config_of(state: dict[str, Any], path: Path | str = "checkpoint") -> Config:
    try:
        return config_from_dict(state["config"], source=f"{path} (config)")
    except ConfigError as exc:
        raise CheckpointError(str(exc)) from None


def check_offsets(state: dict[str, Any], path: Path | str, offsets: tuple[int, ...]) -> None:
    """CheckpointError unless a motion-aware checkpoint was trained with these neighbour offsets
    (its fusions and decoders belong to its window's neighbours); a single-frame checkpoint has no
    window and fits any."""
    cfg = config_of(state, path)
    recorded = cfg.data.neighbour_offsets
    if cfg.model.motion_aware and tuple(recorded) != tuple(offsets):
        raise CheckpointError(
            f"{path} is a motion-aware model of data.offsets {list(recorded)}; this run's window is "
            f"{list(offsets)}: use data.offsets=[{','.join(str(o) for o in recorded)}] or start from a "
            "single-frame checkpoint, whose decoder seeds every neighbour's"
        )


def upgrade_checkpoint(old: Path, new: Path, fill_from: str | None = None) -> None:
    """Rewrite a checkpoint of an earlier spacepose (numpy RNG states pickled inside) as plain data;
    with ``fill_from`` (a preset name, or "defaults": ``spacepose.config``'s dataclass defaults), the
    config keys it lacks take those values.

    This unpickles ``old`` (``weights_only=False``): use it only on files you trust. The result
    loads with ``weights_only=True`` and resumes exactly as the old one did.
    """
    old, new = Path(old), Path(new)
    if not old.is_file():
        raise CheckpointError(f"checkpoint {old} does not exist")
    try:
        state = torch.load(old, map_location="cpu", weights_only=False)
    except Exception as exc:  # torch raises many types for truncated or foreign files
        raise CheckpointError(f"checkpoint {old} cannot be read ({type(exc).__name__}: {exc})") from None
    if not isinstance(state, dict) or "model" not in state or "config" not in state:
        raise CheckpointError(f"{old}: not a spacepose checkpoint (expected a dict with 'model' and 'config')")
    rng = state.get("rng")
    if rng is not None:
        state["rng"] = [plain_rng_state(r) for r in rng] if isinstance(rng, list) else plain_rng_state(rng)
    if fill_from is not None:
        source = Config() if fill_from == "defaults" else load_config(fill_from)
        state["config"] = _filled(config_to_dict(source), state["config"])
    save_checkpoint(new, state)


def _filled(defaults: dict[str, Any], given: dict[str, Any]) -> dict[str, Any]:
    """``given`` with the keys it lacks taken from ``defaults`` (nested dicts merged)."""
    merged = dict(defaults)
    for key, value in given.items():
        merged[key] = _filled(defaults[key], value) if isinstance(value, dict) and isinstance(defaults.get(key), dict) else value
    return merged


