"""The temporal-window study: which neighbours should a pose for frame t see?

    python benchmarks/window_study.py --out runs/windows            # the recorded study
    python benchmarks/window_study.py --out runs/w --steps 20 --seeds 0 --sequences 30   # a smoke run
    python benchmarks/window_study.py --out runs/windows --costs-only   # step and inference costs, in turns

Arms, each fine-tuned for the same optimiser steps from one shared single-frame start (the zoo's
`zoo:cpu-single-frame` encoder, as the demo's arms are), on the demo's generator settings:

- paper   data.offsets [-7, 7]            (look-ahead 7 frames, 0.7 s at 10 Hz)
- causal2 data.offsets [-14, -7]          (no future frame: online)
- causal1 data.offsets [-7]
- long    data.offsets [-14, -7, 7, 14]   (the paper's "longer sequences")
- n-ma    the single-frame model

Sequences are longer than the demo's 16 frames (default 48, same frame count in all: 200 x 48 =
9,600) so that +-14 lies inside most sequences instead of being clamped to their ends. Per arm and
seed: PCK@5/10 (predicted box), mean and median E_q, E_P on the held-out test sequences; the
cost of an optimiser step (batch 32, the median of 3 after a warm-up, `demo.measure_step_seconds`)
and of an inference (one view, batch 32, per frame, the median of 5); the look-ahead. Writes
`OUT/study.jsonl` (one line per arm and seed, appended as each finishes) and prints the markdown
table recorded in benchmarks/results/windows.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import time
from pathlib import Path

import torch

from spacepose.config import Config, validate_config
from spacepose.pipeline.demo import (
    ZOO_START,
    DemoPlan,
    Stage,
    generate_demo_data,
    measure_step_seconds,
    stage_config,
)

ARMS = {
    "paper": (-7, 7),
    "causal2": (-14, -7),
    "causal1": (-7,),
    "long": (-14, -7, 7, 14),
    "n-ma": None,
}
METRICS = ("pck10_pred", "pck5_pred", "e_q_deg", "e_q_deg_median", "e_pose")


def arm_config(plan: DemoPlan, name: str, steps: int) -> Config:
    """The demo's fine-tuning config for one arm, with the arm's window."""
    offsets = ARMS[name]
    cfg = stage_config(plan, Stage(name, name, steps, offsets is not None, plan.start))
    if offsets is not None:
        cfg.data.offsets = offsets
    validate_config(cfg)
    return cfg


def inference_seconds(cfg: Config, dataset, batch_size: int = 32, repeats: int = 5) -> float:
    """Seconds per frame of one forward pass (flow included) on a batch of real test samples."""
    from spacepose.data.samples import TripletDataset
    from spacepose.inference import inference_config
    from spacepose.models import build_model

    samples = TripletDataset(dataset, "test", inference_config(cfg), train=False)
    images = torch.stack([samples[i]["images"] for i in range(min(batch_size, len(samples)))])
    model = build_model(cfg, load_weights=False).eval()
    seconds = []
    with torch.inference_mode():
        for _ in range(repeats + 1):
            t0 = time.perf_counter()
            model(images)
            seconds.append((time.perf_counter() - t0) / len(images))
    return statistics.median(seconds[1:])


def run_arm(plan: DemoPlan, name: str, steps: int, dataset, out: Path) -> dict:
    """Train, evaluate and time one arm; returns its record."""
    from spacepose.models.loading import load_model
    from spacepose.pipeline.evaluate import evaluate_model
    from spacepose.train import train

    cfg = arm_config(plan, name, steps)
    step_s, _ = measure_step_seconds(cfg, dataset)
    infer_s = inference_seconds(cfg, dataset)
    run = out / f"seed{plan.seed}" / name
    t0 = time.monotonic()
    train(cfg, dataset, run, progress=False)
    train_min = (time.monotonic() - t0) / 60
    model, cfg = load_model(run / "best.pt")
    result = evaluate_model(model, cfg, dataset, "test", run / "eval", overlays=0, progress=False,
                            info={"setup": name, "checkpoint": str(run / "best.pt")})
    metrics = result["metrics"]
    return {"arm": name, "seed": plan.seed, "offsets": list(ARMS[name] or []), "steps": steps,
            "look_ahead_frames": result["evaluation"]["look_ahead_frames"],
            "step_s": step_s, "inference_ms_per_frame": 1000 * infer_s, "train_min": train_min,
            **{k: metrics[k] for k in METRICS}}


def measured_costs(plan: DemoPlan, dataset, arms: list[str], repeats: int = 3) -> dict[str, dict[str, float]]:
    """Step and inference cost of each arm, measured in turns (arm after arm, ``repeats`` rounds) so
    that a machine's load changes hit every arm alike; the median of the rounds."""
    rounds: dict[str, list[tuple[float, float]]] = {name: [] for name in arms}
    for _ in range(repeats):
        for name in arms:
            cfg = arm_config(plan, name, 1)
            rounds[name].append((measure_step_seconds(cfg, dataset)[0], inference_seconds(cfg, dataset)))
    return {name: {"step_s": statistics.median(r[0] for r in values),
                   "inference_ms_per_frame": 1000 * statistics.median(r[1] for r in values)}
            for name, values in rounds.items()}


def table(records: list[dict]) -> str:
    """Markdown: one row per arm, each metric as seed values and their mean."""
    lines = ["| arm | offsets | look-ahead (frames) | PCK@10 | PCK@5 | E_q mean (deg) | E_q median (deg) | E_P "
             "| step (s) | inference (ms/frame) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for name in ARMS:
        rows = [r for r in records if r["arm"] == name]
        if not rows:
            continue

        def cell(key: str, digits: int) -> str:
            values = [r[key] for r in rows]
            mean = sum(values) / len(values)
            return " / ".join(f"{v:.{digits}f}" for v in values) + (f" (mean {mean:.{digits}f})" if len(values) > 1 else "")

        lines.append(f"| {name} | {rows[0]['offsets'] or 'none'} | {rows[0]['look_ahead_frames']} | {cell('pck10_pred', 2)} "
                     f"| {cell('pck5_pred', 2)} | {cell('e_q_deg', 2)} | {cell('e_q_deg_median', 2)} | {cell('e_pose', 4)} "
                     f"| {cell('step_s', 3)} | {cell('inference_ms_per_frame', 1)} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--sequences", type=int, default=200)
    parser.add_argument("--frames", type=int, default=48)
    parser.add_argument("--steps", type=int, default=800)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--arms", nargs="+", default=list(ARMS), choices=list(ARMS))
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--costs-only", action="store_true",
                        help="only measure each arm's step and inference cost, in turns (no training)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    held_out = max(2, round(args.sequences * 0.2))
    base = DemoPlan(sequences=args.sequences, frames=args.frames, val_sequences=held_out // 3,
                    test_sequences=held_out - held_out // 3, start=ZOO_START, threads=args.threads)
    dataset_root = generate_demo_data(args.out, base, progress=False)
    from spacepose.data import load_dataset

    dataset = load_dataset(dataset_root)
    if args.costs_only:
        costs = measured_costs(base, dataset, args.arms)
        paper = costs.get("paper", {}).get("step_s")
        for name, cost in costs.items():
            ratio = f", {cost['step_s'] / paper:.2f}x the paper window's step" if paper else ""
            print(f"{name}: step {cost['step_s']:.3f} s (batch 32){ratio}; inference {cost['inference_ms_per_frame']:.2f} ms/frame")
        return
    records = []
    for seed in args.seeds:
        plan = dataclasses.replace(base, seed=seed)
        for name in args.arms:
            record = run_arm(plan, name, args.steps, dataset, args.out)
            records.append(record)
            with open(args.out / "study.jsonl", "a") as handle:
                handle.write(json.dumps(record) + "\n")
            print(json.dumps(record), flush=True)
    print("\n" + table(records))


if __name__ == "__main__":
    main()
