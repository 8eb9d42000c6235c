"""ONNX export of the keypoint networks (the writer; ``runtime.py`` beside it reads the files).

Contract of an exported file (``export_onnx``; ``spacepose export --checkpoint CK --out F.onnx``):

- Inputs (the batch axis ``batch`` is dynamic; H, W are the model's ``data.input_size``, fixed):
    ``images``  uint8 (B, F, 3, H, W), RGB in [0, 255], the temporal window's F frames in time
                order (F = 3: t-g, t, t+g in the paper's window; an N-MA model reads t only)
    ``flow``    float32 (B, F-1, 2, H, W), crop px, t -> each neighbour in offset order (the paper's:
                [t -> t-g, t -> t+g]), channels (u, v); only for a motion-aware model whose flow
                stays outside the graph (below)
- Outputs: ``final`` float32 (B, N, H / s, W / s), the N keypoint heatmaps of frame t (s = the
  heatmap stride, 4 in every preset); with ``motion_maps`` a motion-aware model adds every other
  map its forward returns, under the same names (``prev`` and ``next``, or ``motion``
  (B, F-1, N, h, w) once the network takes a general window), so ``OnnxKeypointNet`` returns
  what the torch network returns.
- Flow: DIS (OpenCV, NumPy) is no torch operation and oracle flow has no estimator, so for those
  the flow is an input that the caller computes; ``OnnxKeypointNet`` computes DIS itself when it is
  not given, exactly as ``MotionAwareKeypointNet.compute_flow`` does. torchvision's RAFT is traced
  into the graph (its 12 refinement steps unrolled; GridSample needs opset >= 16), so a RAFT model
  takes images only, unless exported with ``flow_input=True`` (then the caller gives the flow).
- Metadata: ``metadata_props["spacepose"]`` is a JSON object (``build_metadata``): format version,
  spacepose version, preset name, keypoints, input size, heatmap stride and size, pixel mean and
  std, temporal window (gap, neighbour offsets, window, target slot), motion awareness, flow
  model and where the flow comes from, input and output names, and the whole config
  (``config_to_dict``), from which ``load_onnx_model`` rebuilds the ``Config``.

Exporter: torch's TorchScript-based exporter (``torch.onnx.export(..., dynamo=False)`` with
``dynamic_axes``). On torch 2.14 it exports every preset, RAFT included, with a dynamic batch, in
1-5 s, and needs no onnxscript. The torch.export-based exporter (``dynamo=True``) also exports the
cpu preset with equal parity, but ~8x slower and with onnxscript as a further dependency, and with
RAFT in the graph it specialised the batch axis to the example's size (a file that refuses any
other batch). The traced graph bakes in the Python-level shape checks and the input size; only
the batch stays symbolic, which the tests check by running another batch size.

Files are written atomically (``spacepose.atomic``): a failed export leaves no file, or the previous
one, at ``out``. Files over 2 GiB (protobuf's limit; no preset comes near) are not supported.
onnx and onnxruntime are optional (``pip install 'spacepose[export]'``) and are imported only
inside the functions that need them.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any, Iterator

import torch
from torch import nn

from spacepose.config import Config, config_to_dict
from spacepose.models.onnx.runtime import (
    FLOW_OUTSIDE,
    FORMAT_VERSION,
    METADATA_KEY,
    MIN_OPSET,
    ExportError,
    GraphSpec,
    OnnxKeypointNet,
    _optional,
    temporal_window,
)

# ----------------------------------------------------------------------------------------------
# What the graph takes and gives


def graph_spec(model: nn.Module, cfg: Config, flow_input: bool | None = None) -> GraphSpec:
    """The GraphSpec of exporting ``model`` (outputs: ``final`` only); ExportError when the model
    and the request do not fit.

    flow_input None: the flow is an input for DIS and oracle flow, inside the graph for RAFT.
    """
    if not hasattr(model, "uses_flow"):
        raise ExportError(f"{type(model).__name__} is not a spacepose keypoint network (no uses_flow attribute)")
    motion_aware = bool(model.uses_flow)
    if motion_aware != cfg.model.motion_aware:
        raise ExportError(
            f"the model is {'motion-aware' if motion_aware else 'single-frame'} but its config says "
            f"model.motion_aware = {cfg.model.motion_aware}: pass the config the model was built from"
        )
    flow_model = cfg.model.flow.model
    offsets, _ = temporal_window(cfg)
    if not motion_aware:
        return GraphSpec(False, flow_model, False, ("final",), offsets)
    if flow_input is None:
        flow_input = flow_model in FLOW_OUTSIDE
    if not flow_input and flow_model == "dis":
        raise ExportError(
            "layer 'flow' (DISFlow): model.flow.model = dis runs OpenCV's DIS optical flow in NumPy, "
            "which is no torch operation and cannot be traced into ONNX; export with the flow as an "
            "input (flow_input=True, the default for dis)"
        )
    if not flow_input and flow_model == "oracle":
        raise ExportError(
            "layer 'flow' (OracleFlow): model.flow.model = oracle estimates nothing, so the flow must "
            "be a graph input (flow_input=True, the default for oracle)"
        )
    return GraphSpec(True, flow_model, bool(flow_input), ("final",), offsets)


class _OnnxGraph(nn.Module):
    """The exported function: (images[, flow]) -> a tuple of the named heatmaps.

    ONNX graphs return tuples; the networks return dicts, so this thin wrapper picks ``outputs``
    in order. images: uint8 (B, F, 3, H, W); flow: float32 (B, F-1, 2, H, W) or None (the model
    then computes it, which is how RAFT enters the graph).
    """

    def __init__(self, model: nn.Module, outputs: tuple[str, ...]) -> None:
        super().__init__()
        self.model = model
        self.outputs = outputs

    def forward(self, images: torch.Tensor, flow: torch.Tensor | None = None) -> tuple[torch.Tensor, ...]:
        maps = self.model(images, flow=flow) if flow is not None else self.model(images)
        return tuple(maps[name] for name in self.outputs)


def example_inputs(cfg: Config, spec: GraphSpec, batch: int = 2, seed: int = 0,
                   device: torch.device | str = "cpu") -> tuple[torch.Tensor, ...]:
    """Random inputs of the graph: uint8 images (B, F, 3, H, W) [, float32 flow (B, F-1, 2, H, W), ±4 px].

    Batch 2 by default: a batch of 1 lets the tracer treat broadcasts over the batch as free.
    """
    gen = torch.Generator().manual_seed(seed)
    height, width = cfg.data.input_size
    images = torch.randint(0, 256, (batch, len(spec.window), 3, height, width), dtype=torch.uint8, generator=gen)
    if not spec.flow_input:
        return (images.to(device),)
    flow = 4.0 * torch.randn(batch, len(spec.offsets), 2, height, width, generator=gen)
    return images.to(device), flow.to(device)


# ----------------------------------------------------------------------------------------------
# Export


@contextlib.contextmanager
def _eval_modes(model: nn.Module) -> Iterator[None]:
    """Put every submodule in eval mode and give each its own mode back afterwards.

    The exporter sets and restores the mode of the module it is given recursively: a fresh
    wrapper (training by default) would leave an eval-mode model training (BatchNorm on batch
    statistics) for its next call, and one module's own mode (a frozen encoder) would be lost.
    """
    modes = [(module, module.training) for module in model.modules()]
    model.eval()
    try:
        yield
    finally:
        for module, training in modes:
            module.training = training


@contextlib.contextmanager
def _module_stack(root: nn.Module) -> Iterator[list[str]]:
    """Track the names of the submodules whose forward is running (innermost last).

    After an exception in a forward the list still holds the path to the failing layer, since
    forward hooks are not called when a forward raises.
    """
    stack: list[str] = []

    def enter(name: str) -> None:
        stack.append(name)

    def leave() -> None:  # returns None: a forward hook's return value would replace the output
        if stack:
            stack.pop()

    handles = []
    for name, module in root.named_modules():
        if not name:
            continue
        handles.append(module.register_forward_pre_hook(lambda _m, _a, name=name: enter(name)))
        handles.append(module.register_forward_hook(lambda _m, _a, _o: leave()))
    try:
        yield stack
    finally:
        for handle in handles:
            handle.remove()


def _layer_name(wrapper: _OnnxGraph, name: str) -> str:
    """'model.decoder.final' -> "'decoder.final' (Conv2d)", the network's own submodule name."""
    bare = name[len("model."):] if name.startswith("model.") else name
    try:
        kind = type(wrapper.get_submodule(name)).__name__
    except AttributeError:
        kind = "?"
    return f"'{bare or 'model'}' ({kind})"


def _locate_op(wrapper: _OnnxGraph, inputs: tuple[torch.Tensor, ...], op: str) -> str | None:
    """The submodule whose traced graph holds ``op`` (e.g. 'aten::histc') first, or None.

    Traces once more (only after a failed export): the trace's scope names are module paths.
    """
    try:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")
            traced = torch.jit.trace(wrapper, inputs, check_trace=False)
        for node in traced.inlined_graph.nodes():
            if node.kind() == op and node.scopeName():
                scope = node.scopeName().split("/")[-1]
                return _layer_name(wrapper, scope.removeprefix("__module."))
    except Exception:  # locating is best effort; the exporter's message stays the main information
        return None
    return None


def _trace_to_onnx(wrapper: _OnnxGraph, inputs: tuple[torch.Tensor, ...], spec: GraphSpec,
                   opset: int) -> tuple[bytes, list[tuple[int, ...]]]:
    """The serialised ONNX model of ``wrapper`` on ``inputs`` and the traced output shapes.

    ExportError names the failing layer. The shapes come from a hook on the one traced forward,
    since the exporter leaves the heatmaps' sides symbolic.
    """
    dynamic = {name: {0: "batch"} for name in spec.inputs + spec.outputs}
    buffer = io.BytesIO()
    shapes: list[tuple[int, ...]] = []
    def keep_shapes(_module: nn.Module, _args: Any, out: tuple[torch.Tensor, ...]) -> None:
        shapes.extend(tuple(int(size) for size in t.shape) for t in out)  # sizes are tensors while tracing

    record = wrapper.register_forward_hook(keep_shapes)
    with _module_stack(wrapper) as stack, warnings.catch_warnings():
        # Tracer warnings are the shape checks of the forward, baked in for the fixed input size
        # (and torchvision RAFT's torch.tensor(size), a tensor only while tracing); the deprecation
        # warnings are the choice of exporter documented above; RAFT's InstanceNorm normalises by
        # the input's statistics in eval mode too, which is what "train=True" exports.
        warnings.filterwarnings("ignore", category=torch.jit.TracerWarning)
        warnings.filterwarnings("ignore", message=".*TorchScript-based ONNX export.*")
        warnings.filterwarnings("ignore", message="The feature will be removed", category=DeprecationWarning)
        warnings.filterwarnings("ignore", message=".*operator 'instance_norm' is set to train=True.*")
        warnings.filterwarnings("ignore", message="To copy construct from a tensor")
        try:
            torch.onnx.export(
                wrapper, inputs, buffer, input_names=list(spec.inputs), output_names=list(spec.outputs),
                dynamic_axes=dynamic, opset_version=opset, do_constant_folding=True, dynamo=False,
            )
        except Exception as exc:
            raise _export_error(wrapper, inputs, list(stack), exc, opset) from exc
        finally:
            record.remove()
    return buffer.getvalue(), shapes[: len(spec.outputs)]


def _export_error(wrapper: _OnnxGraph, inputs: tuple[torch.Tensor, ...], stack: list[str],
                  exc: Exception, opset: int) -> ExportError:
    """An ExportError for ``exc``: the layer that ran (tracing) or holds the op (conversion)."""
    message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    if stack:  # the forward itself raised while tracing
        where = f"layer {_layer_name(wrapper, stack[-1])}"
    else:
        match = re.search(r"operator '([\w:.]+)'", message)
        layer = _locate_op(wrapper, inputs, match.group(1)) if match else None
        where = f"layer {layer}" if layer else "the traced graph"
    return ExportError(f"ONNX export (opset {opset}) failed in {where}: {type(exc).__name__}: {message}")


def export_onnx(model: nn.Module, cfg: Config, out: Path, motion_maps: bool = False, opset: int = 17,
                flow_input: bool | None = None) -> dict[str, Any]:
    """Export ``model`` (built from ``cfg``) to the ONNX file ``out``; returns the metadata written.

    The graph maps uint8 images (B, F, 3, H, W) [and float32 flow (B, F-1, 2, H, W), crop px] to
    ``final`` (B, N, H/s, W/s) [and the motion-aware maps under the network's own names with
    ``motion_maps`` on a motion-aware model], batch dynamic (module docstring). ``flow_input``
    None: flow is an input for DIS and oracle, RAFT is in the graph; True keeps RAFT's flow
    outside too. The model's train/eval modes are left as they were. ExportError names the layer
    and the reason of any failure; ``out`` is then untouched.
    """
    from spacepose.atomic import atomic_output

    onnx = _optional("onnx")
    if opset < MIN_OPSET:
        raise ExportError(f"opset {opset}: the deformable fusion and RAFT use GridSample, which needs "
                          f"opset >= {MIN_OPSET}")
    spec = graph_spec(model, cfg, flow_input)
    device = next(model.parameters()).device
    with _eval_modes(model), torch.no_grad():
        if motion_maps and spec.motion_aware:
            spec = replace(spec, outputs=_output_names(model, example_inputs(cfg, spec, batch=1, device=device)))
        wrapper = _OnnxGraph(model, spec.outputs).eval()
        data, shapes = _trace_to_onnx(wrapper, example_inputs(cfg, spec, device=device), spec, opset)
    proto = onnx.load_from_string(data)
    _fix_output_dims(proto, shapes)
    metadata = build_metadata(cfg, spec, opset, (shapes[0][-2], shapes[0][-1]))
    entry = proto.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, json.dumps(metadata)
    proto.doc_string = f"spacepose {cfg.name} keypoint network; metadata_props['{METADATA_KEY}'] describes it"
    try:
        onnx.checker.check_model(proto)
    except Exception as exc:  # onnx raises ValidationError and others
        raise ExportError(f"the exported graph fails onnx.checker: {exc}") from None
    with atomic_output(Path(out)) as tmp:
        tmp.write_bytes(proto.SerializeToString())
    return metadata


def _output_names(model: nn.Module, inputs: tuple[torch.Tensor, ...]) -> tuple[str, ...]:
    """Every output name of the network's forward, ``final`` first (one batch-1 forward)."""
    images, flow = inputs[0], (inputs[1] if len(inputs) > 1 else None)
    names = list(model(images, flow=flow) if flow is not None else model(images))
    if "final" not in names:
        raise ExportError(f"the network returns {names}; expected a 'final' heatmap output")
    return ("final", *(name for name in names if name != "final"))


def _fix_output_dims(proto: Any, shapes: list[tuple[int, ...]]) -> None:
    """Write the traced (K, h, w) into the outputs' declared shapes; the batch stays symbolic."""
    for output, shape in zip(proto.graph.output, shapes):
        for dim, size in zip(list(output.type.tensor_type.shape.dim)[1:], shape[1:]):
            dim.dim_value = int(size)  # setting the value clears the symbolic name (a oneof)


def build_metadata(cfg: Config, spec: GraphSpec, opset: int, heatmap_size: tuple[int, int]) -> dict[str, Any]:
    """The JSON-able description stored in the file (module docstring); sizes in px, (H, W) order."""
    import spacepose
    from spacepose.models.encoder import IMAGENET_MEAN, IMAGENET_STD

    height, width = (int(v) for v in cfg.data.input_size)
    enc = cfg.model.encoder
    frames, neighbours = len(spec.window), len(spec.offsets)
    inputs = [{"name": "images", "dtype": "uint8", "shape": ["batch", frames, 3, height, width]}]
    if spec.flow_input:
        inputs.append({"name": "flow", "dtype": "float32", "shape": ["batch", neighbours, 2, height, width]})
    return {
        "format_version": FORMAT_VERSION,
        "spacepose_version": spacepose.__version__,
        "torch_version": torch.__version__,
        "exporter": "torch.onnx.export (TorchScript, dynamo=False)",
        "opset": opset,
        "preset": cfg.name,
        "num_keypoints": cfg.num_keypoints,
        "input_size": [height, width],
        "heatmap_size": list(heatmap_size),
        "heatmap_stride": [height // max(heatmap_size[0], 1), width // max(heatmap_size[1], 1)],
        "pixel_mean": list(enc.pixel_mean if enc.pixel_mean is not None else IMAGENET_MEAN),
        "pixel_std": list(enc.pixel_std if enc.pixel_std is not None else IMAGENET_STD),
        "gap": int(cfg.data.gap),
        "offsets": list(spec.offsets),  # the neighbours' frame offsets: the flow's order
        "window": list(spec.window),  # every frame offset in time order: the images' frame axis
        "target_slot": spec.target_slot,
        "frames": [f"t{offset:+d}" if offset else "t" for offset in spec.window],
        "motion_aware": spec.motion_aware,
        "flow_model": spec.flow_model,
        "flow_input": spec.flow_input,
        "flow_in_graph": spec.motion_aware and not spec.flow_input,
        "inputs": inputs,
        "outputs": list(spec.outputs),
        "config": config_to_dict(cfg),
    }


# ----------------------------------------------------------------------------------------------
def verify_onnx(path: Path | str, model: nn.Module, batch: int = 2, seed: int = 0,
                threads: int | None = None) -> dict[str, float]:
    """Max abs difference per output between the file (ORT) and ``model`` (torch) on random uint8 images.

    Both get the same flow when the file takes flow (the torch model's own estimate; random for
    oracle), so only the graph is compared. Returns {output name: max |ORT - torch|}.
    """
    net = OnnxKeypointNet(path, threads)
    device = next(model.parameters()).device
    inputs = example_inputs(net.cfg, net.spec, batch=batch, seed=seed)
    images, flow = inputs[0], (inputs[1] if len(inputs) > 1 else None)
    with _eval_modes(model), torch.no_grad():
        if flow is not None and net.cfg.model.flow.model != "oracle":
            flow = model.compute_flow(images.to(device)).cpu()
        reference = model(images.to(device), flow=None if flow is None else flow.to(device))
    outputs = net(images, flow=flow)
    return {name: float((outputs[name] - reference[name].float().cpu()).abs().max()) for name in net.output_names}


# ----------------------------------------------------------------------------------------------
# spacepose export


