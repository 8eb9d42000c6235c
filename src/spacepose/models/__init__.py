"""The keypoint networks, their parts, loss and summary (docs/architecture.md, "Model").

``build_model(cfg)`` gives the motion-aware network of the paper or, with
``model.motion_aware = false``, the single-frame baseline; ``heatmap_loss`` trains both.
"""

from spacepose.models.encoder import (
    ViTEncoder,
    WeightsReport,
    build_encoder,
    load_encoder_weights,
)
from spacepose.models.flow import (
    DISFlow,
    FlowEstimator,
    OracleFlow,
    RAFTFlow,
    build_flow_estimator,
    load_raft_weights,
)
from spacepose.models.fusion import CrossAttentionBlock, MotionFusion, MotionTokens
from spacepose.models.heads import DeformableHeatmapFusion, HeatmapDecoder
from spacepose.models.loss import heatmap_loss
from spacepose.models.network import (
    MotionAwareKeypointNet,
    SingleFrameKeypointNet,
    build_model,
)
from spacepose.models.summary import ModelSummary, model_summary

__all__ = [
    "CrossAttentionBlock",
    "DISFlow",
    "DeformableHeatmapFusion",
    "FlowEstimator",
    "HeatmapDecoder",
    "ModelSummary",
    "MotionAwareKeypointNet",
    "MotionFusion",
    "MotionTokens",
    "OracleFlow",
    "RAFTFlow",
    "SingleFrameKeypointNet",
    "ViTEncoder",
    "WeightsReport",
    "build_encoder",
    "build_flow_estimator",
    "build_model",
    "heatmap_loss",
    "load_encoder_weights",
    "load_raft_weights",
    "model_summary",
]
