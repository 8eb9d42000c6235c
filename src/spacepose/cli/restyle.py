"""``spacepose restyle``: a dataset's images redrawn in a look the generator never draws (same labels)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from spacepose.cli import common

LOOKS = ("polygons", "polygons-hard", "camera")  # spacepose.synthetic.restyle's looks (checked by a test)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", type=Path, required=True, help="a neutral dataset folder (its dataset.json)")
    common.add_out_folder(parser, "the restyled dataset (must be new or empty)")
    parser.add_argument("--look", required=True, metavar="LOOK", help=f"the look to draw: {', '.join(LOOKS)}")
    parser.add_argument("--seed", type=int, default=0, help="master seed (>= 0); same seed, same files")
    parser.add_argument("--split", default="test", metavar="NAME[,NAME]",
                        help="the split(s) whose images are restyled, comma separated (default test); "
                             "the others are copied unchanged")
    parser.add_argument("--effects", default=None, metavar="NAME[,NAME]",
                        help="camera look only: keep these of its effects, the others neutral (default all: "
                             "defocus, bloom, vignetting, colour-cast, noise, gamma, jpeg)")
    common.add_workers(parser, default=0)
    common.add_no_progress(parser)


def run(args: argparse.Namespace) -> int:
    from spacepose.synthetic.restyle import restyle_dataset

    out = restyle_dataset(args.data, args.out, args.look, seed=args.seed, splits=args.split,
                          workers=args.workers, progress=not args.no_progress, effects=args.effects)
    entry = json.loads((out / "dataset.json").read_text(encoding="utf-8"))["restyle"]
    if entry.get("points_match_model") is False:
        print("note: points.json is not the Proba-2-like model's keypoints; the polygon looks draw the "
              "Proba-2-like mesh at the labelled poses, so the labels describe another spacecraft")
    effects = f", effects {', '.join(entry['effects'])}" if args.effects is not None else ""
    print(f"restyled {len(entry['sequences'])} sequence(s) of split(s) {', '.join(entry['splits'])} "
          f"in look {entry['look']!r} (seed {entry['seed']}{effects}) into {out}")
    return 0
