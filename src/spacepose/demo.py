"""``spacepose demo``: the whole system on the embedded synthetic default, on a CPU, in minutes.

1. generate a small Proba-2-like dataset (train / val / test sequences) with ``spacepose generate``'s
   generator: many short sequences at a small image size, since the cpu preset sees 64x64 crops;
2. train the ``cpu`` preset's single-frame baseline (N-MA) from scratch;
3. train the motion-aware model (MA) initialised from the N-MA run (``train.init_from``: encoder and
   both pair decoders; the cross-attention fusion and deformable fusion start fresh). The paper
   starts both from ImageNet weights; with none to download, the N-MA run plays that part, and
   the MA model then learns to use motion in the remaining minutes. So MA has seen N-MA's training
   plus its own: the comparison tells what motion adds on top of the single-frame model, not two
   equal budgets (benchmarks/results/training.md has equal-budget runs);
4. evaluate both on the held-out test sequences (every report file of ``spacepose evaluate``),
   write the MA / N-MA comparison (the paper's Table 2 layout) and print a summary.

The time budget (``--minutes``, 15 by default) is spent as it goes: generation is measured, N-MA
gets ``nma_share`` of what is left after the evaluation reserve, and MA everything up to the
reserve, so the demo ends on time on a slower machine too (each run fits its cosine schedule to
its budget).

Output folder:
  data/           the generated dataset (reused when present and complete)
  ma/, n-ma/      training runs (config.yaml, best.pt, last.pt, model.safetensors, log.jsonl, tb/)
  eval-ma/, eval-n-ma/   evaluation reports (report.md, metrics.json, plots, overlays, predictions.csv)
  comparison.md   MA vs N-MA
  summary.json    the headline numbers and the time each stage took
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from spacepose.config import load_config


@dataclass(frozen=True)
class DemoPlan:
    """What the demo generates and how it spends its time."""

    # Many short sequences with brisk tumbling: the held-out sequences then show attitudes near
    # training ones, which a network trained from scratch for minutes needs (more sequences
    # helped far more than longer ones in the tuning runs of benchmarks/results/training.md).
    sequences: int = 1000
    frames: int = 16
    width: int = 256
    height: int = 192
    splits: tuple[float, float, float] = (84.0, 8.0, 8.0)
    rotation_rate_deg_s: tuple[float, float] = (6.0, 20.0)
    seed: int = 0
    minutes: float = 15.0
    eval_reserve_minutes: float = 2.2  # kept for the two evaluations and the report
    nma_share: float = 0.58  # of the training time left after generation


def _elapsed_minutes(start: float) -> float:
    return (time.monotonic() - start) / 60


def generate_demo_data(out: Path, plan: DemoPlan, progress: bool) -> Path:
    """The demo's dataset at ``out / "data"``; a complete earlier one is reused."""
    from spacepose.synthetic.writer import GeneratorOptions, generate_dataset

    data = out / "data"
    if (data / "dataset.json").exists():
        return data
    options = GeneratorOptions(
        sequences=plan.sequences, frames=plan.frames, width=plan.width, height=plan.height, seed=plan.seed,
        splits=plan.splits, background="mixed", lighting="mixed", overwrite=True,
        rotation_rate_deg_s=plan.rotation_rate_deg_s,
    )
    return generate_dataset(data, options, progress=progress)


def run_demo(out: Path, plan: DemoPlan = DemoPlan(), progress: bool = True) -> dict:
    """Run the demo into ``out``; returns the summary written to ``out / "summary.json"``."""
    from spacepose.compare import collect, comparison_table
    from spacepose.data import load_dataset
    from spacepose.evaluate import evaluate_model
    from spacepose.report import atomic_write_text
    from spacepose.train import train

    start = time.monotonic()
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}

    print(f"[demo] 1/4 generating {plan.sequences} sequences x {plan.frames} frames at {plan.width}x{plan.height}")
    data = generate_demo_data(out, plan, progress)
    dataset = load_dataset(data)
    timings["generate_min"] = _elapsed_minutes(start)

    runs = {"N-MA": "n-ma", "MA": "ma"}
    for step_no, (label, folder) in enumerate(runs.items(), start=2):
        left = plan.minutes - _elapsed_minutes(start) - plan.eval_reserve_minutes
        minutes = left * plan.nma_share if label == "N-MA" else left
        if minutes < 0.5:
            raise ValueError(f"--minutes {plan.minutes} leaves {minutes:.1f} min to train {label}; give the demo more time")
        overrides = [f"train.max_minutes={minutes:.3f}", f"train.seed={plan.seed}", f"name={folder}"]
        if label == "N-MA":
            overrides.append("model.motion_aware=false")
        else:
            # Fine-tuning: a gentler peak rate than from scratch, a short warm-up for the new parts.
            overrides += [f"train.init_from={out / 'n-ma' / 'best.pt'}", "train.lr=5e-4", "train.warmup_steps=20"]
        print(f"[demo] {step_no}/4 training {label} for up to {minutes:.1f} min")
        cfg = load_config("cpu", overrides)
        t0 = time.monotonic()
        train(cfg, dataset, out / folder, progress=progress)
        timings[f"train_{folder}_min"] = _elapsed_minutes(t0)

    print("[demo] 4/4 evaluating on the held-out test sequences")
    from spacepose.checkpoint import load_model

    metrics = {}
    for label, folder in reversed(list(runs.items())):
        t0 = time.monotonic()
        model, cfg = load_model(out / folder / "best.pt")
        metrics[label] = evaluate_model(
            model, cfg, dataset, "test", out / f"eval-{folder}", device=torch.device("cpu"),
            info={"checkpoint": str(out / folder / "best.pt"), "setup": label}, progress=progress,
        )
        timings[f"eval_{folder}_min"] = _elapsed_minutes(t0)

    table = comparison_table(collect([out / "eval-ma", out / "eval-n-ma"], names=["MA", "N-MA"]))
    atomic_write_text(out / "comparison.md", "# MA vs N-MA on the synthetic test sequences\n\n" + table + "\n")
    timings["total_min"] = _elapsed_minutes(start)
    keys = ("pck10_pred", "pck5_pred", "pck1_pred", "pck10_gt", "e_t", "e_q_deg", "e_pose", "failure_rate")
    summary = {
        "out": str(out),
        "test_frames": int(metrics["MA"]["metrics"]["frames"]) if "metrics" in metrics["MA"] else None,
        "results": {label: {k: m.get("metrics", m).get(k) for k in keys} for label, m in metrics.items()},
        "timings": timings,
    }
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    print()
    print(table)
    print()
    print(f"[demo] done in {timings['total_min']:.1f} min; reports: {out / 'eval-ma' / 'report.md'}, "
          f"{out / 'eval-n-ma' / 'report.md'}, {out / 'comparison.md'}")
    return summary


def add_arguments(parser: argparse.ArgumentParser) -> None:
    defaults = DemoPlan()
    parser.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder (default runs/demo)")
    parser.add_argument("--minutes", type=float, default=defaults.minutes, help="total time budget")
    parser.add_argument("--sequences", type=int, default=defaults.sequences)
    parser.add_argument("--frames", type=int, default=defaults.frames, help="frames per sequence")
    parser.add_argument("--size", default=f"{defaults.width}x{defaults.height}", help="image size WxH")
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    from spacepose.config import ConfigError

    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size {args.size!r}: expected WxH, e.g. 640x480") from None
    plan = DemoPlan(sequences=args.sequences, frames=args.frames, width=width, height=height,
                    seed=args.seed, minutes=args.minutes)
    run_demo(args.out, plan, progress=not args.no_progress)
    return 0
