"""Checkpoints: atomic saving, clear loading errors, and the model + config round trip.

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
from spacepose.config import Config, ConfigError, config_from_dict


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable or lacks what is needed; the message names it."""


def atomic_torch_save(obj: Any, path: Path) -> None:
    """``torch.save`` to ``path`` atomically (spacepose.atomic)."""
    with atomic_output(path) as tmp:
        with open(tmp, "wb") as handle:
            torch.save(obj, handle)


def plain_data(value: Any) -> Any:
    """``value`` with numpy scalars and arrays as Python numbers and tensors, paths as strings:
    what ``torch.load(weights_only=True)`` reads back."""
    import numpy as np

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
    from spacepose import zoo

    if zoo.is_zoo_name(path):
        return zoo.read_zoo_model(str(path))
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


def load_model(path: Path, device: str | torch.device = "cpu") -> tuple[torch.nn.Module, Config]:
    """Rebuild the model of a checkpoint (or a run folder: best.pt, else last.pt) in eval mode.

    Weights named in the saved config (encoder ImageNet init, RAFT) are not re-read: the state
    dict holds every parameter, so a checkpoint is self-contained. A ``.onnx`` file exported by
    ``spacepose export`` loads as an ``OnnxKeypointNet`` (ONNX Runtime behind the same call
    contract; the CPU provider, CUDA's where onnxruntime has it) with the config in its metadata.
    """
    from spacepose.models import build_model

    if str(path).endswith(".onnx"):
        from spacepose.models.onnx import load_onnx_model

        return load_onnx_model(path)

    state = load_checkpoint(path, map_location="cpu")
    cfg = config_of(state, path)
    model = build_model(cfg, load_weights=False)
    result = model.load_state_dict(state["model"], strict=False)
    if result.missing_keys or result.unexpected_keys:
        raise CheckpointError(
            f"{path}: weights do not fit the model of its config "
            f"(missing {result.missing_keys[:5]}, unexpected {result.unexpected_keys[:5]})"
        )
    return model.to(device).eval(), cfg


def export_safetensors(model: torch.nn.Module, cfg: Config, path: Path) -> None:
    """Write the model's weights as safetensors with the config as JSON metadata (atomic)."""
    import json

    from safetensors.torch import save_file

    from spacepose.config import config_to_dict

    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    with atomic_output(path) as tmp:
        save_file(tensors, str(tmp), metadata={"config": json.dumps(config_to_dict(cfg))})


def init_from_checkpoint(model: torch.nn.Module, path: Path) -> dict[str, list[str]]:
    """Copy into ``model`` the parameters and buffers of checkpoint ``path`` that fit it.

    A tensor is copied when the model has one of the same name and shape. One renaming rule
    lets a single-frame (N-MA) run seed a motion-aware one: its ``decoder.*`` also fills every
    ``decoders.<i>.*`` (the pair decoders have the single-frame decoder's architecture). Returns
    {"loaded": names filled, "skipped": checkpoint names not used, "missing": model names left at
    their initialisation}; CheckpointError when nothing fits (a checkpoint of another model) and
    when a motion-aware checkpoint's window is not the model's (``check_offsets``).
    """
    state = load_checkpoint(path)
    if getattr(model, "offsets", None) is not None:
        check_offsets(state, path, model.offsets)
    source = state["model"]
    target = model.state_dict()
    mapped: dict[str, torch.Tensor] = {}
    used: set[str] = set()
    for name, tensor in source.items():
        candidates = [name]
        if name.startswith("decoder."):
            rest = name[len("decoder."):]
            candidates += [key for key in target if key.startswith("decoders.") and key.split(".", 2)[2] == rest]
        for candidate in candidates:
            if candidate in target and tuple(target[candidate].shape) == tuple(tensor.shape):
                mapped[candidate] = tensor
                used.add(name)
    if not mapped:
        raise CheckpointError(f"train.init_from = {path}: no tensor of the checkpoint fits this model")
    model.load_state_dict({**target, **mapped})
    return {
        "loaded": sorted(mapped),
        "skipped": sorted(set(source) - used),
        "missing": sorted(set(target) - set(mapped)),
    }


def upgrade_checkpoint(old: Path, new: Path) -> None:
    """Rewrite a checkpoint of an earlier spacepose (numpy RNG states pickled inside) as plain data.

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
        state["rng"] = [_plain_rng(r) for r in rng] if isinstance(rng, list) else _plain_rng(rng)
    save_checkpoint(new, state)


def _plain_rng(state: dict[str, Any]) -> dict[str, Any]:
    """An RNG-state dict with numpy's tuple state as plain data (``train.rng_state``'s layout)."""
    numpy_state = state.get("numpy")
    if isinstance(numpy_state, tuple):
        state = {**state, "numpy": numpy_state_as_plain_data(numpy_state)}
    return state


def numpy_state_as_plain_data(state: tuple) -> dict[str, Any]:
    """``np.random.get_state()``'s tuple as a dict of a tensor and numbers (``weights_only`` loads it)."""
    import numpy as np

    kind, keys, position, has_gauss, cached_gaussian = state
    return {"kind": str(kind), "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
            "position": int(position), "has_gauss": int(has_gauss), "cached_gaussian": float(cached_gaussian)}


def numpy_state_from_plain_data(saved: dict[str, Any]) -> tuple:
    """The inverse of ``numpy_state_as_plain_data``: the tuple ``np.random.set_state`` takes."""
    import numpy as np

    keys = saved["keys"].numpy().astype(np.uint32)
    return (saved["kind"], keys, saved["position"], saved["has_gauss"], saved["cached_gaussian"])
