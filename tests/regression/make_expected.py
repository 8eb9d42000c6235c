"""Write the regression test's fixed checkpoint and expected predictions (tests/test_regression.py).

Run once, from the repository root, when predictions are meant to change:
``python tests/regression/make_expected.py``. The checkpoint is a tiny motion-aware network with
random weights (seed 0) and DARK decoding; the expected predictions are its keypoints,
confidences, boxes and PnP poses on the test split of ``test_evaluate.write_dataset``, for
annotated crops, annotated crops with two turned views, and tracked crops (with the search
budget, and searching every unplaced frame as before the budget existed).

History: recorded before the inference code was split into modules and reproduced bit for bit
after it; the tracked case re-recorded when tracked crops moved to the pose track and detection to
a confidence scale search. When sequence inference became one module with a search budget (a run
of frames nothing places is searched for once, not on every frame), the earlier tracked record
became ``tracked_search_every_frame`` (reproduced with ``track.search_every=1``, within the
tolerances of another CPU) and ``tracked`` was recorded anew: this random-weight network is unsure
on every frame, exactly the case the budget changes. ``python tests/regression/make_expected.py
--case NAME`` records one case and keeps the others. Every case was recorded anew when the pose
step's refinement came to weight each inlier by its heatmap peak (``eval.refine_weights``); the
keypoints moved only within the tolerances of another CPU (they do not depend on the pose step
in the annotated cases; the tracked crops follow the poses).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from test_evaluate import save_tiny_checkpoint, tiny_config, write_dataset  # noqa: E402

CHECKPOINT = HERE / "tiny_ma.pt"
EXPECTED = HERE / "expected.npz"
# name: (crop mode, test-time turns, overrides)
CASES = {"annotated": ("annotated", 1, ()), "annotated_2_turns": ("annotated", 2, ()),
         "tracked": ("tracked", 1, ()), "tracked_search_every_frame": ("tracked", 1, ("track.search_every=1",))}
FIELDS = ("keypoints", "confidence", "boxes")
POSE_FIELDS = ("q", "t", "success", "inliers", "reprojection_px")


def regression_config():
    cfg = tiny_config(motion_aware=True, name="regression")
    cfg.data.heatmap.decode = "dark"
    cfg.data.augment.rotation_deg = 180.0  # so two turned views are allowed
    return cfg


def predictions_for(data_root: Path, crop: str, rotations: int, overrides: tuple[str, ...] = ()):
    """The predictions the current code gives for one case."""
    from spacepose.config import with_inference_overrides
    from spacepose.data import load_dataset
    from spacepose.inference import predict_split, with_test_rotations
    from spacepose.models.loading import load_model

    torch.set_num_threads(1)
    model, cfg = load_model(CHECKPOINT, torch.device("cpu"))
    cfg = with_test_rotations(with_inference_overrides(cfg, list(overrides)), rotations)
    dataset = load_dataset(data_root)
    predictions, _ = predict_split(model, cfg, dataset, "test", torch.device("cpu"), crop=crop, workers=0, progress=False)
    return predictions


def training_outcome(data_root: Path, run_dir: Path) -> dict[str, np.ndarray]:
    """Three optimiser steps from the checkpoint's config, then a validation: the weights'
    fingerprint and the validation metrics."""
    from spacepose.data import load_dataset
    from spacepose.train import parameter_fingerprint, train

    torch.set_num_threads(1)
    cfg = regression_config()
    cfg.train.batch_size, cfg.train.micro_batch, cfg.train.steps, cfg.train.warmup_steps = 4, 4, 3, 1
    cfg.data.cache, cfg.train.flow_cache = False, False
    result = train(cfg, load_dataset(data_root), run_dir, progress=False, val_split="test")
    from spacepose.models.loading import load_model

    model, _ = load_model(run_dir / "last.pt", torch.device("cpu"))
    metrics = sorted(result.last_metrics.items())
    return {"train/fingerprint": np.array(parameter_fingerprint(model)),
            "train/metric_names": np.array([k for k, _ in metrics]),
            "train/metric_values": np.array([v for _, v in metrics], dtype=np.float64)}


def as_arrays(predictions, prefix: str) -> dict[str, np.ndarray]:
    arrays = {f"{prefix}/{name}": np.asarray(getattr(predictions, name)) for name in FIELDS}
    arrays.update({f"{prefix}/pose_{name}": np.asarray(getattr(predictions.poses, name)) for name in POSE_FIELDS})
    return arrays


def main(argv: list[str] | None = None) -> None:
    import argparse

    parser = argparse.ArgumentParser(description="record the regression test's expected predictions")
    parser.add_argument("--case", choices=list(CASES), default=None, help="record this case only, keep the others")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        root = write_dataset(Path(tmp) / "data", {"train": ["RT000"], "test": ["RT001", "RT002"]}, frames=8)
        if not CHECKPOINT.exists():
            save_tiny_checkpoint(CHECKPOINT, regression_config(), seed=0)
        if args.case is not None:
            arrays = {k: v for k, v in np.load(EXPECTED).items() if not k.startswith(args.case + "/")}
            arrays.update(as_arrays(predictions_for(root, *CASES[args.case]), args.case))
            np.savez_compressed(EXPECTED, **arrays)
            print(f"wrote case {args.case} into {EXPECTED}")
            return
        arrays: dict[str, np.ndarray] = {}
        for name, case in CASES.items():
            arrays.update(as_arrays(predictions_for(root, *case), name))
        arrays.update(training_outcome(root, Path(tmp) / "run"))
        arrays["torch_version"] = np.array(torch.__version__)
        arrays["cpu_capability"] = np.array(torch.backends.cpu.get_cpu_capability())
        np.savez_compressed(EXPECTED, **arrays)
    print(f"wrote {EXPECTED} ({len(arrays)} arrays)")


if __name__ == "__main__":
    main()
