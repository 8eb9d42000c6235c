"""``spacepose upgrade-checkpoint OLD NEW``: an earlier spacepose checkpoint, rewritten as plain data.

Checkpoints are read with ``torch.load(weights_only=True)`` (``spacepose.weights.checkpoint``); those written
before that rule pickled numpy RNG states and are refused. This command unpickles OLD, so run it
only on a file you trust, and writes NEW, which loads safely and resumes as OLD did.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("old", type=Path, help="the checkpoint to convert (it is unpickled: trusted files only)")
    parser.add_argument("new", type=Path, help="where to write the converted checkpoint")
    parser.add_argument("--fill-from", default=None, metavar="PRESET",
                        help="take the config keys the old checkpoint lacks from this preset (e.g. cpu), or from "
                             "spacepose's dataclass defaults (defaults)")


def run(args: argparse.Namespace) -> int:
    from spacepose.weights.checkpoint import CheckpointError, upgrade_checkpoint

    if args.new.resolve() == args.old.resolve():
        raise CheckpointError(f"{args.new}: write the converted checkpoint to a new file; the old one is kept")
    upgrade_checkpoint(args.old, args.new, fill_from=args.fill_from)
    print(f"wrote {args.new}")
    return 0
