"""What each of `paper-plus`'s (and the `cpu` preset's) decoding and pose changes buys over the paper's.

    python benchmarks/paper_vs_plus.py --checkpoint zoo:cpu-single-frame --data runs/zoo/data --split test

Evaluates one checkpoint on one split with the `paper` preset's decoding and PnP (argmax; OpenCV's
solvePnPRansac defaults: 8 px, 100 iterations, confidence 0.99, SOLVEPNP_ITERATIVE; every keypoint;
no refinement), then adds `paper-plus`'s changes and then the `cpu` preset's two further ones, one
at a time in the order of VARIANTS, so each row shows what that change adds to the ones above it.
The network, its weights and its
test-time views (the checkpoint's eval.test_rotations) stay the same: only the keys below change.
Results are in benchmarks/results/evaluation.md ("paper vs paper-plus").
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import torch

from spacepose.config import load_config
from spacepose.data import load_dataset
from spacepose.models.loading import load_model
from spacepose.pipeline.evaluate import evaluate_model

PAPER, PLUS, CPU = load_config("paper"), load_config("paper-plus"), load_config("cpu")
# (row label, the eval keys that change, whether DARK decoding is on), cumulative.
VARIANTS = (
    ("paper: argmax, OpenCV RANSAC defaults", {}, False),
    ("+ DARK decoding", {}, True),
    ("+ threshold max(5 px, 5 % of the crop diagonal)",
     {"ransac_reprojection_px": PLUS.eval.ransac_reprojection_px, "ransac_reprojection_crop": PLUS.eval.ransac_reprojection_crop}, True),
    ("+ SQPnP minimal solver, 200 iterations, confidence 0.999 (= paper-plus)",
     {"pnp_solver": PLUS.eval.pnp_solver, "ransac_iterations": PLUS.eval.ransac_iterations,
      "ransac_confidence": PLUS.eval.ransac_confidence}, True),
    # The cpu preset's two further steps, which paper-plus does not take (no gain measured).
    ("+ keypoints under confidence 0.1 dropped (cpu)", {"min_confidence": CPU.eval.min_confidence}, True),
    ("+ LM refinement on the inliers (= cpu)", {"refine": CPU.eval.refine}, True),
)
HEADER = ("| decoding and pose | PCK@10 pred | PCK@5 pred | E_t (m) | E_q mean / median (deg) | E_q all frames (deg) "
          "| E_P | failures | eval (s) |\n|---|---|---|---|---|---|---|---|---|")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True, help="a checkpoint, run folder or zoo:NAME")
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--split", default="test")
    parser.add_argument("--out", type=Path, default=Path("runs/bench-paper-vs-plus"))
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    model, cfg = load_model(args.checkpoint)
    dataset = load_dataset(args.data)
    print(f"{args.checkpoint} on {args.data} / {args.split}, {cfg.eval.test_rotations} view(s)\n\n{HEADER}", flush=True)
    changed: dict = {}
    for number, (label, keys, dark) in enumerate(VARIANTS):
        changed.update(keys)
        paper_eval = {f.name: getattr(PAPER.eval, f.name) for f in dataclasses.fields(PAPER.eval)
                      if f.name not in ("batch_size", "test_rotations")}
        eval_cfg = dataclasses.replace(cfg.eval, **{**paper_eval, **changed})
        heatmap = dataclasses.replace(cfg.data.heatmap, decode="dark" if dark else "argmax")
        variant = dataclasses.replace(cfg, eval=eval_cfg, data=dataclasses.replace(cfg.data, heatmap=heatmap))
        start = time.perf_counter()
        m = evaluate_model(model, variant, dataset, args.split, args.out / f"variant{number}", device=torch.device("cpu"),
                           overlays=0, info={"checkpoint": str(args.checkpoint), "setup": label}, progress=False)["metrics"]
        print(f"| {label} | {m['pck10_pred']:.2f} | {m['pck5_pred']:.2f} | {m['e_t']:.3f} | "
              f"{m['e_q_deg']:.2f} / {m['e_q_deg_median']:.2f} | {m['e_q_deg_all']:.2f} | {m['e_pose']:.3f} | "
              f"{m['pose_failures']} | {time.perf_counter() - start:.0f} |", flush=True)


if __name__ == "__main__":
    main()
