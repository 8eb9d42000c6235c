"""``spacepose zoo``: list the shipped weights, or rebuild one entry from its recipe.

    spacepose zoo list
    spacepose zoo reproduce cpu-single-frame --out runs/zoo   # generate, train, evaluate, package
"""

from __future__ import annotations

import argparse
import json

from spacepose.cli import common


def list_entries() -> str:
    """The zoo as text: one paragraph per entry."""
    from spacepose.weights.zoo import ENTRIES

    lines = []
    for entry in ENTRIES:
        size = f"{entry.path.stat().st_size / 2**20:.1f} MiB" if entry.path.is_file() else "missing"
        metrics = ", ".join(f"{k} {v:.3g}" for k, v in entry.held_out.items())
        lines += [f"zoo:{entry.name}  ({size}, sha256 {entry.sha256[:16]}...)",
                  f"  {entry.summary}",
                  f"  recipe: preset {entry.recipe.preset} + {' '.join(entry.recipe.overrides)} "
                  f"({entry.recipe.steps:,} steps), data {json.dumps(entry.recipe.generate)}",
                  f"  held-out test: {metrics or 'not recorded'}; record: {entry.record}", ""]
    return "\n".join(lines).rstrip() + "\n"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="zoo_command", required=True, metavar="ACTION")
    sub.add_parser("list", help="the shipped weights, their recipes and held-out metrics")
    rebuild = sub.add_parser("reproduce", help="rebuild an entry from its recipe (generate, train, evaluate, package)")
    rebuild.add_argument("name", help="entry name, e.g. cpu-single-frame")
    common.add_out_folder(rebuild, "the data, run, evaluation and weights")
    common.add_no_progress(rebuild)


def run(args: argparse.Namespace) -> int:
    from spacepose.weights.zoo import zoo_entry

    if args.zoo_command == "list":
        print(list_entries(), end="")
        return 0
    from spacepose.pipeline.zoo import reproduce

    reproduce(zoo_entry(args.name), args.out, progress=not args.no_progress)
    return 0

