"""``spacepose export``: a checkpoint -> OUT/model.onnx, checked against PyTorch with ONNX Runtime."""

from __future__ import annotations

import argparse

from spacepose.cli import common

MIN_OPSET = 16  # spacepose.models.onnx.MIN_OPSET (checked by a test)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    common.add_checkpoint(parser)
    common.add_out_folder(parser, "model.onnx")
    parser.add_argument("--motion-maps", action="store_true",
                        help="also output the motion-aware maps of the neighbours (motion-aware models)")
    parser.add_argument("--opset", type=int, default=17, help=f"ONNX opset (>= {MIN_OPSET}; default 17)")
    parser.add_argument("--flow-input", action="store_true",
                        help="keep RAFT flow outside the graph as an input (DIS and oracle flow always are)")


def run(args: argparse.Namespace) -> int:
    """Load the checkpoint on the CPU, export it, check ORT against torch on a random batch of 2."""
    import torch

    from spacepose.models.loading import load_model
    from spacepose.models.onnx import (
        PARITY_TOLERANCE,
        ExportError,
        export_onnx,
        verify_onnx,
    )

    out = args.out / "model.onnx"
    model, cfg = load_model(args.checkpoint, torch.device("cpu"))
    args.out.mkdir(parents=True, exist_ok=True)
    metadata = export_onnx(model, cfg, out, motion_maps=args.motion_maps, opset=args.opset,
                           flow_input=True if args.flow_input else None)
    differences = verify_onnx(out, model)
    shown = ", ".join(f"{name} {value:.2e}" for name, value in differences.items())
    if max(differences.values()) > PARITY_TOLERANCE:
        out.unlink(missing_ok=True)
        raise ExportError(f"ONNX Runtime and PyTorch disagree on a random batch of 2 (max abs difference "
                          f"{shown}; tolerance {PARITY_TOLERANCE:g}); {out} was removed")
    inputs = ", ".join(f"{i['name']} {i['dtype']} {tuple(i['shape'])}" for i in metadata["inputs"])
    print(f"wrote {out}: inputs {inputs}; outputs {', '.join(metadata['outputs'])}")
    print(f"parity on a random batch of 2 (max abs difference, ORT vs PyTorch): {shown}")
    return 0
