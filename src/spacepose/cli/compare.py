"""``spacepose compare``: evaluations side by side (the paper's Table 2), printed and optionally written."""

from __future__ import annotations

import argparse
from pathlib import Path

from spacepose.cli import common


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("evaluations", nargs="+", type=Path, metavar="RUN_OR_REPORT",
                        help="evaluation folders, metrics.json files or run folders with eval/")
    parser.add_argument("--names", nargs="+", default=None, help="row names, one per evaluation (e.g. MA N-MA FE)")
    parser.add_argument("--pck", choices=("pred", "gt"), default="pred",
                        help="PCK normalisation: predicted-keypoint box (the paper, default) or ground-truth box")
    common.add_out_folder(parser, "also write the table to comparison.md there", required=False)


def run(args: argparse.Namespace) -> int:
    from spacepose.atomic import atomic_write_text
    from spacepose.reports.comparison import collect, comparison_table

    text = comparison_table(collect(args.evaluations, args.names), args.pck)
    print(text, end="")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.out / "comparison.md", text)
    return 0
