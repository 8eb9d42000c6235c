"""Validation PCK@10 against wall-clock minutes from one or more training runs' log.jsonl.

    python benchmarks/learning_curve.py runs/demo/ma runs/demo/n-ma

Prints a markdown table per run (epoch, step, minutes, PCK@10 with the ground-truth and the
predicted-keypoint box, E_q) as recorded in benchmarks/results/training.md.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def curve(run: Path) -> list[dict]:
    records = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines() if line.strip()]
    return [r for r in records if r.get("kind") == "val"]


def main(runs: list[str]) -> None:
    for run in map(Path, runs):
        print(f"\n{run}\n")
        print("| epoch | step | minutes | PCK@10 gt box (%) | PCK@10 pred box (%) | E_q (deg) |")
        print("|---|---|---|---|---|---|")
        for r in curve(run):
            print(f"| {r['epoch']} | {r['step']} | {r['minutes']:.2f} | {r['pck10_gt']:.1f} | {r['pck10_pred']:.1f} "
                  f"| {r.get('e_q_deg', float('nan')):.1f} |")


if __name__ == "__main__":
    main(sys.argv[1:])
