"""How inference runs: its device, its view of the config, and the checks before it starts."""

from __future__ import annotations

import contextlib
import copy
import dataclasses
from pathlib import Path

import torch

from spacepose.config import Config, ConfigError, check_test_rotations
from spacepose.data.records import DataError, Dataset
from spacepose.resources import capped_threads


def resolve_device(name: str | None) -> torch.device:
    """"cuda" / "cuda:N" / "cpu" / "auto" or None (CUDA when available) -> torch.device; ConfigError
    for a missing GPU or a name that is none of these."""
    if name is None or name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise ConfigError(f"--device {name!r}: not a device name; use cpu, cuda or cuda:N") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"--device {name}: CUDA is not available on this machine; use --device cpu")
    return device


def autocast(device: torch.device, cfg: Config) -> contextlib.AbstractContextManager:
    """The network's autocast on CUDA per ``infer.autocast`` (none: fp32); nothing on the CPU."""
    if device.type != "cuda" or cfg.infer.autocast == "none":
        return contextlib.nullcontext()
    dtype = torch.float16 if cfg.infer.autocast == "fp16" else torch.bfloat16
    return torch.autocast("cuda", dtype=dtype)


def inference_device(requested: str | None, cfg: Config) -> torch.device:
    """The device inference runs on: ``requested`` (a --device flag), else ``infer.device``."""
    return resolve_device(requested if requested is not None else cfg.infer.device)


def set_inference_threads(cfg: Config, device: torch.device) -> None:
    """torch's intra-op threads on the CPU per ``infer.threads`` (0: left as they are), capped by the cores."""
    if cfg.infer.threads > 0 and device.type == "cpu":
        torch.set_num_threads(capped_threads(cfg.infer.threads))


def inference_config(cfg: Config) -> Config:
    """A copy of ``cfg`` with every frame a target and neighbours clamped at the edges."""
    cfg = copy.deepcopy(cfg)
    cfg.data.edge_policy = "clamp"
    cfg.data.target_stride = 1
    return cfg


def with_test_rotations(cfg: Config, rotations: int | None, key: str = "--test-rotations") -> Config:
    """``cfg`` with ``eval.test_rotations`` overridden by ``rotations`` (None: unchanged); ConfigError,
    naming ``key``, when the model's config cannot take that many turns."""
    if rotations is None:
        return cfg
    check_test_rotations(cfg, rotations, key)
    return dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, test_rotations=rotations))


def window_description(cfg: Config, fps: float | None) -> str:
    """The model's temporal window and look-ahead in frames and seconds, e.g. "frames t-7, t, t+7;
    look-ahead 7 frames (0.70 s at 10 Hz)"; the single-frame model sees frame t alone."""
    if not cfg.model.motion_aware:
        return "frame t alone (single-frame model); look-ahead 0 frames"
    names = ", ".join("t" if o == 0 else f"t{o:+d}" for o in cfg.data.window)
    ahead = cfg.data.look_ahead
    seconds = f" ({ahead / fps:.2f} s at {fps:g} Hz)" if fps else ""
    return f"frames {names}; look-ahead {ahead} frames{seconds}" + (" (causal)" if ahead == 0 else "")


def needs_oracle_flow(model: torch.nn.Module, cfg: Config) -> bool:
    """Whether the model takes ground-truth flow from the samples (``model.flow.model = oracle``)."""
    return bool(getattr(model, "uses_flow", False)) and cfg.model.flow.model == "oracle"


def check_keypoint_count(dataset: Dataset, cfg: Config, checkpoint: Path | str) -> None:
    """DataError when the dataset's 3D keypoints do not match the checkpoint's keypoint count."""
    if dataset.num_keypoints != cfg.num_keypoints:
        raise DataError(
            f"checkpoint {checkpoint} predicts {cfg.num_keypoints} keypoints but the keypoint file of "
            f"{dataset.root} has {dataset.num_keypoints}; pass --points with the {cfg.num_keypoints} "
            "3D keypoints the model was trained on"
        )


def model_for_inference(checkpoint: Path | str, device: str | None, overrides: list[str] | None = None,
                        test_rotations: int | None = None) -> tuple[torch.nn.Module, Config, torch.device]:
    """A checkpoint's model in eval mode on its inference device, its config with the command's
    ``eval.*`` / ``infer.*`` / ``track.*`` overrides and ``--test-rotations``, torch threads set
    per ``infer.threads``; ``track.confidence_scale`` resolved against the checkpoint's validation
    (``models.loading.with_confidence_scale``). CheckpointError and ConfigError name the file or key."""
    from spacepose.config import with_inference_overrides
    from spacepose.models.loading import load_model, with_confidence_scale
    from spacepose.weights.checkpoint import load_checkpoint

    model, cfg = load_model(checkpoint, "cpu")
    cfg = with_test_rotations(with_inference_overrides(cfg, overrides or []), test_rotations)
    # Asked for by an override (the checkpoint's own setting was resolved by load_model).
    if cfg.track.confidence_scale != "absolute":
        state = {} if str(checkpoint).endswith(".onnx") else load_checkpoint(checkpoint)
        cfg = with_confidence_scale(cfg, state, checkpoint)
    torch_device = inference_device(device, cfg)
    set_inference_threads(cfg, torch_device)
    return model.to(torch_device).eval(), cfg, torch_device
