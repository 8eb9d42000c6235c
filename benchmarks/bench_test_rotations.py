"""What averaging the heatmaps over turned crops buys: one checkpoint evaluated with 1, 2 and 4 views.

    python benchmarks/bench_test_rotations.py --checkpoint runs/demo/ma --data runs/demo/data --split test

Evaluates the checkpoint on the split once per ``eval.test_rotations`` value (1: one view; 2: 0 and
180 deg; 4: every quarter turn), through ``spacepose.evaluate.evaluate_checkpoint`` (reports under
``--out``/rot<N>), and prints one markdown row per value: PCK@10 / PCK@5 (predicted and
ground-truth box), E_t, E_q mean and median, E_P, PnP failures and the wall time of the whole
evaluation. The checkpoint's model must have been trained on every turn (rotation_deg >= 180).
Results are in benchmarks/results/evaluation.md.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from spacepose.pipeline.evaluate import evaluate_checkpoint

HEADER = (
    "| views | PCK@10 pred | PCK@10 gt | PCK@5 pred | E_t (m) | E_q mean / median (deg) | E_P | failures | eval (s) |\n"
    "|---|---|---|---|---|---|---|---|---|"
)


def row(rotations: int, m: dict, seconds: float) -> str:
    return (
        f"| {rotations} | {m['pck10_pred']:.2f} | {m['pck10_gt']:.2f} | {m['pck5_pred']:.2f} | {m['e_t']:.3f} | "
        f"{m['e_q_deg']:.2f} / {m['e_q_deg_median']:.2f} | {m['e_pose']:.3f} | {m['pose_failures']} | {seconds:.0f} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--split", default="test")
    parser.add_argument("--out", type=Path, default=Path("runs/bench-test-rotations"))
    parser.add_argument("--rotations", type=int, nargs="+", default=[1, 2, 4], choices=(1, 2, 4))
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"{args.checkpoint} on {args.data} / {args.split}\n\n{HEADER}", flush=True)
    for rotations in args.rotations:
        start = time.perf_counter()
        result = evaluate_checkpoint(
            args.checkpoint, args.data, args.out / f"rot{rotations}", split=args.split, overlays=0,
            progress=False, test_rotations=rotations,
        )
        print(row(rotations, result["metrics"], time.perf_counter() - start), flush=True)


if __name__ == "__main__":
    main()
