"""``spacepose demo``: the whole system on the embedded synthetic default, on a CPU, in minutes.

1. generate a small Proba-2-like dataset (train / val / test sequences) with ``spacepose generate``'s
   generator: many short sequences at a small image size, since the cpu preset sees 64x64 crops;
2. train the ``cpu`` preset's single-frame model from scratch (``single-frame/``). The paper
   starts from ImageNet weights; with none to download, this run plays that part for both arms;
3. from it (``train.init_from``), train for the same wall time each: the motion-aware model (MA:
   encoder and both pair decoders start from the single-frame run, the cross-attention fusion and
   deformable fusion fresh) and the single-frame baseline N-MA continued without motion. Same
   start, same data, same minutes: the difference is what motion buys at this budget (MA does
   fewer, costlier steps: the flow, the second pair and the fusion);
4. evaluate both on the held-out test sequences (every report file of ``spacepose evaluate``),
   write the MA / N-MA comparison (the paper's Table 2 layout) and print a summary.

The time budget (``--minutes``, 15 by default) is spent as it goes: generation is measured, the
single-frame stage gets ``init_share`` of what is left after the evaluation reserve, and the two
arms get equal training minutes from the rest, so the demo ends on time on a slower machine too
(each run fits its cosine schedule to its budget).

Output folder:
  data/           the generated dataset (reused when it was generated with the same plan)
  single-frame/, ma/, n-ma/   training runs (config.yaml, best.pt, last.pt, model.safetensors,
                  log.jsonl, tb/, init_from.json)
  eval-ma/, eval-n-ma/   evaluation reports (report.md, metrics.json, plots, overlays, predictions.csv)
  comparison.md   MA vs N-MA
  summary.json    the headline numbers and the time each stage took
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from spacepose.config import ConfigError, load_config


@dataclass(frozen=True)
class DemoPlan:
    """What the demo generates and how it spends its time."""

    # Many short sequences with brisk tumbling: the held-out sequences then show attitudes near
    # training ones, which a network trained from scratch for minutes needs. More sequences helped
    # far more than longer ones (benchmarks/results/training.md); 2,500 against 1,000 cut the MA
    # model's mean E_q from 19.9 to 16.9 deg on a common 6,400-frame test set (session 7), for
    # 0.7 min more of generation and sample caches.
    sequences: int = 2500
    frames: int = 16
    width: int = 256
    height: int = 192
    held_out_sequences: int = 80  # each for val and test (8 % each of a plan under 1,000 sequences)
    rotation_rate_deg_s: tuple[float, float] = (6.0, 20.0)
    seed: int = 0
    minutes: float = 15.0
    # Kept for the two evaluations and the report: ~0.4 min here with four test-time turns
    # (eval.test_rotations); the rest is slack so that the demo ends within its 15 minutes.
    eval_reserve_minutes: float = 0.8
    init_share: float = 0.46  # of the training time left after generation, for the shared stage
    # Per arm, outside train.max_minutes: building the sample cache (~0.8 min for the MA arm's
    # 37,440 three-frame triplets, ~0.4 for N-MA's single frames), the final validation, files.
    run_overhead_minutes: float = 0.75

    def __post_init__(self) -> None:
        if self.sequences < 3 or self.held_out_sequences < 1:
            raise ConfigError(f"the demo needs >= 3 sequences and >= 1 held out (train, val and test); "
                              f"got --sequences {self.sequences}, held_out_sequences {self.held_out_sequences}")

    @property
    def splits(self) -> tuple[float, float, float]:
        """Generator shares (train, val, test) that hold out ``held_out_sequences`` each."""
        held_out = min(self.held_out_sequences, max(1, round(0.08 * self.sequences)))
        return (float(self.sequences - 2 * held_out), float(held_out), float(held_out))


def _elapsed_minutes(start: float) -> float:
    return (time.monotonic() - start) / 60


def generate_demo_data(out: Path, plan: DemoPlan, progress: bool) -> Path:
    """The demo's dataset at ``out / "data"``; a complete earlier one is reused."""
    from spacepose.synthetic.writer import GeneratorOptions, generate_dataset

    data = out / "data"
    options = GeneratorOptions(
        sequences=plan.sequences, frames=plan.frames, width=plan.width, height=plan.height, seed=plan.seed,
        splits=plan.splits, background="mixed", lighting="mixed", overwrite=True,
        rotation_rate_deg_s=plan.rotation_rate_deg_s,
    )
    if _same_generator_options(data / "dataset.json", options):
        return data
    return generate_dataset(data, options, progress=progress)


def _same_generator_options(path: Path, options) -> bool:
    """Whether ``path`` (a dataset.json) records a complete dataset generated with ``options``."""
    if not path.exists():
        return False
    try:
        recorded = json.loads(path.read_text())["generator"]["options"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    expected = json.loads(json.dumps(dataclasses.asdict(options)))
    keys = ("sequences", "frames", "width", "height", "seed", "splits", "rotation_rate_deg_s")
    return all(recorded.get(key) == expected[key] for key in keys)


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
    steps: dict[str, int] = {}

    print(f"[demo] 1/4 generating {plan.sequences} sequences x {plan.frames} frames at {plan.width}x{plan.height}")
    data = generate_demo_data(out, plan, progress)
    dataset = load_dataset(data)
    timings["generate_min"] = _elapsed_minutes(start)

    stages = [("single-frame", "single-frame"), ("MA", "ma"), ("N-MA", "n-ma")]
    # The demo's own run and report folders are products of this run: an earlier demo's would mix
    # its logs (log.jsonl appends) and checkpoints with these.
    for folder in [f for _, f in stages] + ["eval-ma", "eval-n-ma"]:
        if (out / folder).exists():
            shutil.rmtree(out / folder)
    arm_minutes = 0.0
    for step_no, (label, folder) in enumerate(stages):
        left = plan.minutes - _elapsed_minutes(start) - plan.eval_reserve_minutes
        if step_no == 0:
            minutes = left * plan.init_share
        else:
            # Both arms get the same training minutes, fixed before the first one starts; each
            # run also spends ~0.2 min outside its budget (sample cache, final validation, files).
            arm_minutes = arm_minutes or (left - 2 * plan.run_overhead_minutes) / 2
            minutes = arm_minutes
        if minutes < 0.5:
            raise ValueError(f"--minutes {plan.minutes} leaves {minutes:.1f} min to train {label}; give the demo more time")
        overrides = [f"train.max_minutes={minutes:.3f}", f"train.seed={plan.seed}", f"name={folder}"]
        if label != "MA":
            overrides.append("model.motion_aware=false")
        if step_no > 0:
            # Fine-tuning: the preset's warm-start rate (train.warm_start_lr_ratio x train.lr), a
            # short warm-up for the new parts.
            preset = load_config("cpu").train
            fine_tune_lr = preset.lr * preset.warm_start_lr_ratio
            overrides += [f"train.init_from={out / 'single-frame' / 'best.pt'}", f"train.lr={fine_tune_lr}",
                          "train.warmup_steps=20"]
        print(f"[demo] {2 + min(step_no, 1)}/4 training {label} for up to {minutes:.1f} min")
        cfg = load_config("cpu", overrides)
        t0 = time.monotonic()
        result = train(cfg, dataset, out / folder, progress=progress)
        timings[f"train_{folder}_min"] = _elapsed_minutes(t0)
        steps[folder] = result.steps

    runs = {"MA": "ma", "N-MA": "n-ma"}
    print("[demo] 4/4 evaluating on the held-out test sequences")
    from spacepose.checkpoint import load_model

    metrics = {}
    for label, folder in runs.items():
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
    keys = ("pck10_pred", "pck5_pred", "pck1_pred", "pck10_gt", "e_t", "e_t_median", "e_q_deg", "e_q_deg_median",
            "e_pose", "failure_rate")
    summary = {
        "out": str(out),
        "test_frames": int(metrics["MA"]["metrics"]["frames"]) if "metrics" in metrics["MA"] else None,
        "results": {label: {k: m.get("metrics", m).get(k) for k in keys} for label, m in metrics.items()},
        "timings": timings,
        "optimizer_steps": steps,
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
    parser.add_argument("--sequences", type=int, default=defaults.sequences,
                        help=f"sequences to generate; {defaults.held_out_sequences} each are held out for val and test "
                             f"(default {defaults.sequences})")
    parser.add_argument("--frames", type=int, default=defaults.frames, help="frames per sequence")
    parser.add_argument("--size", default=f"{defaults.width}x{defaults.height}", help="image size WxH")
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size {args.size!r}: expected WxH, e.g. 640x480") from None
    plan = DemoPlan(sequences=args.sequences, frames=args.frames, width=width, height=height,
                    seed=args.seed, minutes=args.minutes)
    run_demo(args.out, plan, progress=not args.no_progress)
    return 0
