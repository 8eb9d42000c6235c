"""The demo's results side by side: one row per arm of each `spacepose demo` output folder.

    for seed in 0 1 2; do spacepose demo --seed $seed --out runs/demo-seed$seed; done
    python benchmarks/demo_table.py runs/demo-seed0 runs/demo-seed1 runs/demo-seed2

Reads each folder's summary.json and prints a markdown table (PCK@10 / PCK@5 / PCK@1 with the
predicted-keypoint box, E_t, E_q mean and median, E_P, PnP failures, the arm's steps, minutes and
samples/s), then MA minus N-MA per folder and its mean: the paper's comparison at equal steps.
Results are in benchmarks/results/demo.md.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folders", nargs="+", type=Path, help="spacepose demo output folders")
    args = parser.parse_args()
    print("| demo | arm | PCK@10 | PCK@5 | PCK@1 | E_t (m) | E_q mean / median (deg) | E_P | failures | steps | minutes | samples/s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    gaps = []
    for folder in args.folders:
        summary = json.loads((folder / "summary.json").read_text())
        for arm, stage in (("MA", "ma"), ("N-MA", "n-ma")):
            r, s = summary["results"][arm], summary["stages"][stage]
            print(f"| {folder.name} (seed {summary['plan']['seed']}) | {arm} | {r['pck10_pred']:.2f} | {r['pck5_pred']:.2f} | "
                  f"{r['pck1_pred']:.2f} | {r['e_t']:.3f} | {r['e_q_deg']:.2f} / {r['e_q_deg_median']:.2f} | "
                  f"{r['e_pose']:.3f} | {r['failure_rate'] * summary['test_frames']:.0f} | {s['steps']} | "
                  f"{s['minutes']:.1f} | {s['samples_per_s']:.0f} |")
        ma, nma = summary["results"]["MA"], summary["results"]["N-MA"]
        gaps.append({k: ma[k] - nma[k] for k in ("pck10_pred", "pck5_pred", "pck1_pred", "e_q_deg")})
    print("\n| demo | MA - N-MA: PCK@10 | PCK@5 | PCK@1 | E_q (deg) |\n|---|---|---|---|---|")
    for folder, gap in zip(args.folders, gaps):
        print(f"| {folder.name} | {gap['pck10_pred']:+.2f} | {gap['pck5_pred']:+.2f} | {gap['pck1_pred']:+.2f} | {gap['e_q_deg']:+.2f} |")
    mean = {k: sum(g[k] for g in gaps) / len(gaps) for k in gaps[0]}
    print(f"| mean of {len(gaps)} | {mean['pck10_pred']:+.2f} | {mean['pck5_pred']:+.2f} | {mean['pck1_pred']:+.2f} | "
          f"{mean['e_q_deg']:+.2f} |")


if __name__ == "__main__":
    main()
