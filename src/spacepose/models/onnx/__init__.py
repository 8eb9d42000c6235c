"""ONNX files of the keypoint networks: the writer (``writer.py``: ``export_onnx``, ``verify_onnx``)
and the runtime that reads them (``runtime.py``: ``OnnxKeypointNet``, ``load_onnx_model``), side by
side because they share one contract (stated in ``writer.py``'s docstring)."""

from spacepose.models.onnx.runtime import (
    EXTRA_MESSAGE,
    FLOW_OUTSIDE,
    FORMAT_VERSION,
    METADATA_KEY,
    MIN_OPSET,
    PARITY_TOLERANCE,
    ExportError,
    GraphSpec,
    MissingExportExtra,
    OnnxKeypointNet,
    load_onnx_model,
    read_onnx_metadata,
    spec_of_metadata,
    temporal_window,
)
from spacepose.models.onnx.writer import (
    build_metadata,
    example_inputs,
    export_onnx,
    graph_spec,
    verify_onnx,
)

__all__ = [
    "EXTRA_MESSAGE", "FLOW_OUTSIDE", "FORMAT_VERSION", "METADATA_KEY", "MIN_OPSET", "PARITY_TOLERANCE",
    "ExportError", "GraphSpec", "MissingExportExtra", "OnnxKeypointNet", "build_metadata", "example_inputs",
    "export_onnx", "graph_spec", "load_onnx_model", "read_onnx_metadata", "spec_of_metadata",
    "temporal_window", "verify_onnx",
]
