"""``spacepose adapt``: label-free adaptation to your own footage, self-training through the tracker.

    spacepose adapt --checkpoint CK --images DIR --camera camera.json --points points.json \
        --synthetic DATA --out RUN [--rounds 2] [--steps 400] [--synthetic-drop 0.5] \
        [--mode self-training|tta]
    spacepose adapt --checkpoint CK --data DIR --split S --synthetic DATA --out RUN [--test-split T]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from spacepose.cli import common

MODES = ("self-training", "tta")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    common.add_checkpoint(parser)
    common.add_footage(parser, "a dataset folder whose --split is the footage (labels never trained on)",
                       "the split of --data that is the footage (default test)")
    parser.add_argument("--synthetic", type=Path, required=True,
                        help="a labelled synthetic dataset of the same spacecraft (its train split is mixed in)")
    common.add_out_folder(parser, "round-<k>/ runs, adapt.json, adapted.pt")
    parser.add_argument("--mode", choices=MODES, default="self-training",
                        help="self-training (fine-tune on tracked pseudo-labels) or tta (re-estimate normalisation statistics)")
    parser.add_argument("--rounds", type=int, default=2, help="self-training rounds (default 2)")
    parser.add_argument("--steps", type=int, default=400, help="optimiser steps per round (default 400)")
    # The defaults live in AdaptPlan (this module must not import torch for --help).
    parser.add_argument("--lr-ratio", type=float, default=None,
                        help="the rounds' learning rate over the checkpoint's fine-tuning rate (default 0.25)")
    parser.add_argument("--footage-repeats", type=int, default=None,
                        help="times each pseudo-labelled sequence enters a round's training split beside the "
                             "synthetic one, the footage's share of the batches (default 1)")
    parser.add_argument("--synthetic-drop", type=float, default=None,
                        help="points of PCK@10 on --synthetic's val split a round may lose against the model "
                             "before adaptation (default 0.5)")
    parser.add_argument("--max-view-spread", type=float, default=None, metavar="DEG",
                        help="keep a frame's pseudo-label only where each test-time view's own pose lies within "
                             "DEG of the averaged one (eval.view_spread; default: every supported frame)")
    parser.add_argument("--test-split", default=None,
                        help="a labelled split of --data to evaluate before and after (never trained on)")
    common.add_device(parser)
    common.add_no_progress(parser)
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE",
                        help="settings for the rounds, e.g. train.batch_size=16; eval.*, infer.* and track.* "
                             "ones steer the tracking too, e.g. track.sure_confidence=0.5")


def run(args: argparse.Namespace) -> int:
    from spacepose.config import INFERENCE_SECTIONS, ConfigError
    from spacepose.data import load_dataset
    from spacepose.pipeline.adapt import AdaptPlan, adapt, adapt_statistics

    given = {"synthetic_drop": args.synthetic_drop, "lr_ratio": args.lr_ratio, "footage_repeats": args.footage_repeats,
             "max_view_spread_deg": args.max_view_spread}
    plan = AdaptPlan(rounds=args.rounds, steps=args.steps,  # checks the values before any loading
                     **{key: value for key, value in given.items() if value is not None})
    stray = [text for text in args.overrides if not text.startswith(INFERENCE_SECTIONS)]
    if args.mode == "tta" and stray:  # before the footage is read (a video is extracted first)
        raise ConfigError(f"--mode tta trains nothing, so {', '.join(stray)} has nothing to apply to: "
                          "its overrides may only be eval.*, infer.* and track.* ones")
    footage, split = common.load_footage(args)
    synthetic = load_dataset(args.synthetic)
    from spacepose.inference.options import resolve_device

    device = resolve_device(args.device)
    if args.mode == "tta":
        record = adapt_statistics(args.checkpoint, footage, split, args.out, device=device, synthetic=synthetic,
                                  plan=plan, overrides=args.overrides)
    else:
        record = adapt(args.checkpoint, footage, split, synthetic, args.out, plan, device=device,
                       overrides=args.overrides, progress=not args.no_progress)
    for entry in record["rounds"]:
        error = entry.get("pseudo_label_error")
        shown = f"; pseudo-label E_q {error['e_q_deg']:.2f} deg (labels never trained on)" if error else ""
        if entry.get("synthetic_val"):
            shown += f"; synthetic val PCK@10 {entry['synthetic_val']['pck10']:.2f} %"
        print(f"round {entry['round']}: {entry['pseudo_labels']} supported frames ({100 * entry['supported_share']:.1f} %), "
              f"per-frame to track {entry['disagreement_deg']:.2f} deg{shown}")
    if record.get("visibility"):
        print(f"pseudo-label visibility: {record['visibility']}")
    if record.get("stopped"):
        print(f"note: {record['stopped']}")
    if args.test_split is not None and args.data is not None:
        _evaluate_before_after(args, record)
    print(f"spacepose adapt: kept {record['kept']}; model {args.out / 'adapted.pt'}; record {args.out / 'adapt.json'}")
    return 0


def _evaluate_before_after(args: argparse.Namespace, record: dict) -> None:
    """The held-out test split evaluated with the model before and after (annotated crops)."""
    from spacepose.pipeline.evaluate import evaluate_checkpoint

    for name, checkpoint in (("before", args.checkpoint), ("after", args.out / "adapted.pt")):
        result = evaluate_checkpoint(checkpoint, args.data, args.out / f"eval-{name}", split=args.test_split,
                                     format=args.format, camera=args.camera, points=args.points, overlays=0,
                                     device=args.device, progress=False)
        m = result["metrics"]
        print(f"  {args.test_split} {name}: PCK@10 {m['pck10_pred']:.2f} %  E_q {m['e_q_deg']:.2f} deg")
