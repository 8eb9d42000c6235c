"""Models from weights: a checkpoint, a run folder, a zoo entry or an ONNX file -> a model in eval
mode and its config; warm starts from another checkpoint; the safetensors form of a model.

The checkpoint file format is ``spacepose.weights.checkpoint``'s; building a network from a config
is ``spacepose.models.network.build_model``'s. This module joins the two.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import torch
from timm.layers import resample_abs_pos_embed

from spacepose.atomic import atomic_output
from spacepose.config import CPU_CONFIDENCE_MEDIAN, Config
from spacepose.models.network import build_model
from spacepose.weights.checkpoint import (
    CheckpointError,
    check_offsets,
    config_of,
    load_checkpoint,
)

POSITION_EMBEDDING = "encoder.vit.pos_embed"  # the ViT encoder's (1, rows x cols, D) grid of positions


def load_model(path: Path, device: str | torch.device = "cpu") -> tuple[torch.nn.Module, Config]:
    """Rebuild the model of a checkpoint (or a run folder: best.pt, else last.pt) in eval mode.

    Weights named in the saved config (encoder ImageNet init, RAFT) are not re-read: the state
    dict holds every parameter, so a checkpoint is self-contained. A ``.onnx`` file exported by
    ``spacepose export`` loads as an ``OnnxKeypointNet`` (ONNX Runtime behind the same call
    contract; the CPU provider, CUDA's where onnxruntime has it) with the config in its metadata.
    """


    if str(path).endswith(".onnx"):
        from spacepose.models.onnx import load_onnx_model

        return load_onnx_model(path)

    state = load_checkpoint(path, map_location="cpu")
    cfg = with_confidence_scale(config_of(state, path), state, path)
    model = build_model(cfg, load_weights=False)
    result = model.load_state_dict(state["model"], strict=False)
    if result.missing_keys or result.unexpected_keys:
        raise CheckpointError(
            f"{path}: weights do not fit the model of its config "
            f"(missing {result.missing_keys[:5]}, unexpected {result.unexpected_keys[:5]})"
        )
    return model.to(device).eval(), cfg


def scaled_sure_confidence(sure_confidence: float, median: float) -> float:
    """``sure_confidence`` (stated for the cpu preset's scale) on the scale of a model whose typical
    frame has confidence ``median``: times ``median / CPU_CONFIDENCE_MEDIAN``, at most 1."""
    return round(min(1.0, sure_confidence * median / CPU_CONFIDENCE_MEDIAN), 4)


def with_confidence_scale(cfg: Config, state: dict, path: Path | str) -> Config:
    """``cfg`` with ``track.confidence_scale`` "validation" resolved: ``track.sure_confidence`` times
    the checkpoint's median validation confidence (``state["metrics"]["confidence_median"]``, written
    by training's validation) over ``CPU_CONFIDENCE_MEDIAN`` (at most 1), and ``confidence_scale``
    "absolute"; otherwise ``cfg`` itself. A checkpoint that records no such median (a zoo entry, an
    export, one trained before it was recorded) is a CheckpointError naming the file."""
    if cfg.track.confidence_scale == "absolute":
        return cfg
    median = (state.get("metrics") or {}).get("confidence_median")
    if median is None or not math.isfinite(float(median)):
        raise CheckpointError(
            f"{path}: track.confidence_scale = validation asks for the checkpoint's median validation confidence, "
            "which it does not record (a zoo entry, an exported model or a checkpoint trained before it was "
            "recorded); set track.confidence_scale=absolute and track.sure_confidence=VALUE instead")
    sure = scaled_sure_confidence(cfg.track.sure_confidence, float(median))
    track = dataclasses.replace(cfg.track, sure_confidence=sure, confidence_scale="absolute")
    return dataclasses.replace(cfg, track=track)


def export_safetensors(model: torch.nn.Module, cfg: Config, path: Path) -> None:
    """Write the model's weights as safetensors with the config as JSON metadata (atomic)."""
    import json

    from safetensors.torch import save_file

    from spacepose.config import config_to_dict

    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    with atomic_output(path) as tmp:
        save_file(tensors, str(tmp), metadata={"config": json.dumps(config_to_dict(cfg))})


def init_from_checkpoint(model: torch.nn.Module, path: Path | str) -> dict[str, list[str]]:
    """Copy into ``model`` the parameters and buffers of checkpoint ``path`` that fit it.

    A tensor is copied when the model has one of the same name and shape. One renaming rule
    lets a single-frame (N-MA) run seed a motion-aware one: its ``decoder.*`` also fills every
    ``decoders.<i>.*`` (the pair decoders have the single-frame decoder's architecture). A
    checkpoint trained at another crop size has another token grid: its encoder's position
    embedding is resampled to the model's grid (bicubic, as ``model.encoder.weights`` does), where
    the shape rule alone would leave it at its random initialisation. Returns {"loaded": names
    filled, "skipped": checkpoint names not used, "missing": model names left at their
    initialisation, "resampled": names resampled to the model's grid}; CheckpointError when nothing
    fits (a checkpoint of another model) and when a motion-aware checkpoint's window is not the
    model's (``check_offsets``).
    """
    state = load_checkpoint(path)
    if getattr(model, "offsets", None) is not None:
        check_offsets(state, path, model.offsets)
    target = model.state_dict()
    source, resampled = _position_embedding_on_model_grid(state, path, model, target)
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
        "resampled": resampled,
    }


def _position_embedding_on_model_grid(state: dict, path: Path | str, model: torch.nn.Module,
                                      target: dict[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], list[str]]:
    """The checkpoint's tensors with ``encoder.vit.pos_embed`` resampled from the checkpoint's token
    grid (its config's input size over its patch size) to the model's, when the two differ and the
    embedding width is the same; and the names resampled."""
    source = dict(state["model"])
    encoder = getattr(model, "encoder", None)
    tensor = source.get(POSITION_EMBEDDING)
    model_tensor = target.get(POSITION_EMBEDDING)
    if encoder is None or tensor is None or model_tensor is None or tensor.shape == model_tensor.shape:
        return source, []
    if tensor.dim() != 3 or tensor.shape[-1] != model_tensor.shape[-1]:
        return source, []  # another width: another encoder, which the shape rule skips
    cfg = config_of(state, path)
    height, width = cfg.data.input_size
    patch = cfg.model.encoder.patch_size
    old_grid = [height // patch, width // patch]
    if old_grid[0] * old_grid[1] != tensor.shape[1]:
        raise CheckpointError(f"{path}: {POSITION_EMBEDDING} holds {tensor.shape[1]} positions; its config's "
                              f"{height}x{width} input at patch {patch} gives {old_grid[0]}x{old_grid[1]}")
    source[POSITION_EMBEDDING] = resample_abs_pos_embed(tensor, new_size=list(encoder.grid_size),
                                                        old_size=old_grid, num_prefix_tokens=0)
    return source, [POSITION_EMBEDDING]
