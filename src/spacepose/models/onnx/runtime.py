"""ONNX Runtime behind the torch network's call contract: ``OnnxKeypointNet``, ``load_onnx_model``.

Reads files written by ``spacepose export`` (``writer.py`` beside it, whose docstring states the
file's contract: inputs ``images`` uint8 (B, F, 3, H, W) [and ``flow`` float32 (B, F-1, 2, H, W)],
outputs ``final`` [and the motion-aware maps], metadata ``metadata_props["spacepose"]``). A file
without that metadata is refused (CheckpointError). onnx and onnxruntime are optional
(``pip install 'spacepose[export]'``) and imported only inside the functions that need them.
"""

from __future__ import annotations

import importlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from spacepose.config import Config, ConfigError, config_from_dict, window_of
from spacepose.weights.checkpoint import CheckpointError

FORMAT_VERSION = 1
METADATA_KEY = "spacepose"
MIN_OPSET = 16  # GridSample (deformable fusion, RAFT's correlation lookup) entered ONNX at opset 16
PARITY_TOLERANCE = 1e-4  # max abs heatmap difference the CLI accepts between ORT and torch
EXTRA_MESSAGE = "ONNX export needs the export extra: pip install 'spacepose[export]'"
FLOW_OUTSIDE = ("dis", "oracle")  # flow models that cannot be traced: their flow is a graph input


class ExportError(ValueError):
    """An export that cannot be done or failed; the message names the layer and the reason."""


class MissingExportExtra(ExportError, ImportError):
    """onnx or onnxruntime is not installed."""


def _optional(name: str) -> Any:
    """Import onnx / onnxruntime, or MissingExportExtra with the install line."""
    try:
        return importlib.import_module(name)
    except ImportError:
        raise MissingExportExtra(f"{EXTRA_MESSAGE} ({name} is not installed)") from None


def temporal_window(cfg: Config) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(neighbour offsets, window) in frames: e.g. ((-7, 7), (-7, 0, 7)) for the paper's g = 7."""
    return cfg.data.neighbour_offsets, cfg.data.window


@dataclass(frozen=True)
class GraphSpec:
    """Inputs and outputs of one export: names, the window, and whether the flow is a graph input.

    offsets: the neighbours' frame offsets (flow order); window: every frame offset in time order
    (the images' frame axis), 0 at ``target_slot``.
    """

    motion_aware: bool
    flow_model: str
    flow_input: bool
    outputs: tuple[str, ...]
    offsets: tuple[int, ...] = (-7, 7)

    @property
    def window(self) -> tuple[int, ...]:
        return window_of(self.offsets)

    @property
    def target_slot(self) -> int:
        return self.window.index(0)

    @property
    def neighbour_slots(self) -> tuple[int, ...]:
        """The frame-axis indices of the neighbours, in ``offsets`` order."""
        return tuple(slot for slot in range(len(self.window)) if slot != self.target_slot)

    @property
    def inputs(self) -> tuple[str, ...]:
        return ("images", "flow") if self.flow_input else ("images",)


def spec_of_metadata(metadata: dict[str, Any]) -> GraphSpec:
    """The GraphSpec an exported file was made with, from its metadata."""
    return GraphSpec(bool(metadata["motion_aware"]), str(metadata["flow_model"]), bool(metadata["flow_input"]),
                     tuple(metadata["outputs"]), tuple(int(o) for o in metadata["offsets"]))


REQUIRED_KEYS = ("format_version", "config", "motion_aware", "flow_model", "flow_input", "outputs", "input_size",
                 "offsets")


def read_onnx_metadata(path: Path | str) -> dict[str, Any]:
    """The spacepose metadata of an ONNX file; CheckpointError naming the file otherwise."""
    onnx = _optional("onnx")
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"ONNX model {path} does not exist")
    try:
        proto = onnx.load(str(path), load_external_data=False)
    except Exception as exc:  # protobuf's DecodeError and others for a file that is not ONNX
        raise CheckpointError(f"{path} is not an ONNX model ({type(exc).__name__}: {exc})") from None
    if proto.ir_version == 0 or len(proto.graph.node) == 0:  # protobuf parses some foreign bytes as empty
        raise CheckpointError(f"{path} is not an ONNX model (no graph)")
    props = {entry.key: entry.value for entry in proto.metadata_props}
    if METADATA_KEY not in props:
        raise CheckpointError(f"{path} has no spacepose metadata; export it with `spacepose export`")
    try:
        metadata = json.loads(props[METADATA_KEY])
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{path}: its spacepose metadata is not valid JSON ({exc})") from None
    missing = [key for key in REQUIRED_KEYS if not isinstance(metadata, dict) or key not in metadata]
    if missing:
        raise CheckpointError(f"{path}: its spacepose metadata lacks {missing}; re-export it with `spacepose export`")
    if metadata["format_version"] > FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: spacepose ONNX format {metadata['format_version']} is newer than this spacepose "
            f"reads ({FORMAT_VERSION}); upgrade spacepose"
        )
    return metadata


def _providers(ort: Any) -> list[str]:
    """CUDA first where this onnxruntime has it, the CPU always."""
    available = ort.get_available_providers()
    return [p for p in ("CUDAExecutionProvider",) if p in available] + ["CPUExecutionProvider"]


class OnnxKeypointNet:
    """An exported network run by ONNX Runtime behind the torch network's call contract.

    ``net(images, flow=None)`` -> {"final": (B, N, h, w)[, the exported motion maps]} float32 torch
    tensors on the images' device. images: (B, F, 3, H, W) uint8 (float [0, 1] is rounded to uint8,
    the graph's input type) or, for a single-frame model, (B, 3, H, W); H, W the exported size.
    flow: float (B, F-1, 2, H, W) crop px when the file takes flow; computed by ``compute_flow``
    when None (DIS, like the torch model; oracle flow must be given). A single-frame model
    ignores ``flow``, as the torch one does.

    Attributes: ``uses_flow`` (motion-aware), ``flow_input``, ``cfg`` (rebuilt from the metadata),
    ``metadata``, ``spec`` (window and names), ``output_names``, ``session``, ``path``. ``eval``,
    ``train`` and ``to`` return self (the session's providers decide where it runs), so callers
    can treat it like the torch module.
    """

    def __init__(self, path: Path | str, threads: int | None = None) -> None:
        ort = _optional("onnxruntime")
        self.path = Path(path)
        self.metadata = read_onnx_metadata(self.path)
        try:
            self.cfg = config_from_dict(self.metadata["config"], source=f"{self.path} (spacepose metadata)")
        except ConfigError as exc:
            raise CheckpointError(str(exc)) from None
        self.spec = spec_of_metadata(self.metadata)
        self.uses_flow = self.spec.motion_aware
        self.flow_input = self.spec.flow_input
        self.output_names = list(self.spec.outputs)
        self.input_size = tuple(int(v) for v in self.metadata["input_size"])
        options = ort.SessionOptions()
        options.log_severity_level = 3  # errors only: ORT's notes on unused initialisers are noise here
        if threads:
            options.intra_op_num_threads = int(threads)
            options.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(self.path), options, providers=_providers(ort))
        self._flow_estimator: nn.Module | None = None

    def eval(self) -> OnnxKeypointNet:
        return self

    def train(self, mode: bool = True) -> OnnxKeypointNet:
        return self

    def to(self, *args: Any, **kwargs: Any) -> OnnxKeypointNet:
        return self

    def _window(self, images: torch.Tensor) -> torch.Tensor:
        """images as the graph takes them: uint8 (B, F, 3, H, W) on the CPU; ValueError otherwise."""
        height, width = self.input_size
        frames = len(self.spec.window)
        if isinstance(images, torch.Tensor) and images.dim() == 4 and not self.uses_flow:
            images = images.unsqueeze(1).expand(-1, frames, -1, -1, -1)  # the graph reads frame t only
        if not isinstance(images, torch.Tensor) or tuple(images.shape[1:]) != (frames, 3, height, width):
            got = tuple(images.shape) if isinstance(images, torch.Tensor) else type(images).__name__
            names = ", ".join(self.metadata.get("frames", []))
            raise ValueError(f"images: expected (B, {frames}, 3, {height}, {width}) (frames {names}; RGB), got {got}")
        if images.dtype != torch.uint8:
            if not images.is_floating_point():
                raise ValueError(f"images: expected uint8 [0, 255] or float [0, 1], got {images.dtype}")
            images = (images.float() * 255.0).round().clamp(0, 255).to(torch.uint8)
        return images.detach().cpu()

    def compute_flow(self, images: torch.Tensor) -> torch.Tensor:
        """Flow of a window batch (B, F, 3, H, W) -> float32 (B, F-1, 2, H, W), t -> each neighbour, crop px.

        What ``MotionAwareKeypointNet.compute_flow`` does with the same frozen estimator (DIS needs no
        weights; oracle raises its own error). A RAFT model keeps RAFT in the graph, or, exported
        with the flow as input, has no RAFT weights here: ValueError.
        """
        from spacepose.models import build_flow_estimator

        if not self.uses_flow:
            raise ValueError(f"{self.path}: a single-frame model uses no flow")
        if self.cfg.model.flow.model not in FLOW_OUTSIDE:
            where = ("inside its graph" if not self.flow_input
                     else "by the exporting model, whose RAFT weights are not in this file")
            raise ValueError(f"{self.path}: its {self.cfg.model.flow.model} flow is computed {where}; "
                             "pass flow= (from the torch model) or export with RAFT in the graph")
        if self._flow_estimator is None:
            self._flow_estimator = build_flow_estimator(self.cfg.model.flow)
        images = self._window(images)
        spec, batch = self.spec, images.shape[0]
        with torch.no_grad():
            target = images[:, spec.target_slot]
            # Every pair in one call, in the order of MotionAwareKeypointNet.compute_flow.
            flow = self._flow_estimator(torch.cat([target] * len(spec.offsets)),
                                        torch.cat([images[:, slot] for slot in spec.neighbour_slots]))
        return flow.view(len(spec.offsets), batch, *flow.shape[1:]).transpose(0, 1).contiguous()

    def _flow_feed(self, images: torch.Tensor, flow: torch.Tensor | None) -> torch.Tensor:
        """The flow input (B, F-1, 2, H, W) float32 on the CPU: given (checked) or computed."""
        if flow is None:
            return self.compute_flow(images)
        expected = (images.shape[0], len(self.spec.offsets), 2, *self.input_size)
        if not isinstance(flow, torch.Tensor) or tuple(flow.shape) != expected or not flow.is_floating_point():
            got = f"{tuple(flow.shape)} {flow.dtype}" if isinstance(flow, torch.Tensor) else type(flow).__name__
            raise ValueError(f"flow: expected float {expected} (t -> each neighbour {list(self.spec.offsets)}; "
                             f"u, v in crop px), got {got}")
        return flow.detach().float().cpu()

    def __call__(self, images: torch.Tensor, flow: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        import numpy as np

        device = images.device if isinstance(images, torch.Tensor) else torch.device("cpu")
        window = self._window(images)
        feeds = {"images": np.ascontiguousarray(window.numpy())}
        if self.flow_input:
            feeds["flow"] = np.ascontiguousarray(self._flow_feed(window, flow).numpy())
        elif flow is not None and self.uses_flow:
            raise ValueError(f"{self.path}: this export computes {self.cfg.model.flow.model} flow inside its graph "
                             "and takes no flow; export with flow_input=True to give flow")
        arrays = self.session.run(self.output_names, feeds)
        return {name: torch.from_numpy(array).float().to(device) for name, array in zip(self.output_names, arrays)}


def load_onnx_model(path: Path | str, threads: int | None = None) -> tuple[OnnxKeypointNet, Config]:
    """An exported model and its rebuilt config; ``threads``: ORT intra-op threads (None: ORT's default)."""
    net = OnnxKeypointNet(path, threads)
    return net, net.cfg
