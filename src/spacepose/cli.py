"""The ``spacepose`` command. Each subcommand's arguments and work live in its own module; this file
only lists them, so ``spacepose --help`` shows the whole pipeline in order.

Errors that users can cause (bad data, bad config, missing files) are raised as ``DataError`` or
``ConfigError`` and printed as one clear line with exit status 2, never as a traceback.
"""

from __future__ import annotations

import argparse
import sys

from spacepose.config import ConfigError
from spacepose.data.records import DataError


def build_parser() -> argparse.ArgumentParser:
    # Imports are inside the function so that `spacepose --help` stays fast and a subcommand's heavy
    # dependencies (torch, moderngl) load only when it runs.
    from spacepose import compare, demo, evaluate, export, predict, show_config, track, train, upgrade
    from spacepose.data import validate
    from spacepose.synthetic import cli as generate
    from spacepose.synthetic import restyle
    from spacepose.zoo import cli as zoo

    parser = argparse.ArgumentParser(
        prog="spacepose", description="Motion-aware monocular 6-DoF spacecraft pose estimation."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    commands = [
        ("config", "print a preset's resolved configuration, each value with its source", show_config),
        ("generate", "write a synthetic sequence dataset: the built-in Proba-2-like model or your own mesh", generate),
        ("restyle", "redraw a dataset's images in a look the generator never draws (same scenes, same labels)", restyle),
        ("validate-data", "check a dataset folder and report its contents", validate),
        ("train", "train a keypoint network", train),
        ("evaluate", "evaluate a checkpoint on a labelled split and write a report", evaluate),
        ("predict", "predict poses for unlabelled image sequences", predict),
        ("track", "track poses over image sequences: per-frame PnP filtered on SE(3), look-alike hypotheses", track),
        ("compare", "compare evaluations side by side (the paper's Table 2)", compare),
        ("demo", "generate data, fine-tune MA and N-MA from the zoo on the CPU, evaluate and compare", demo),
        ("export", "export a checkpoint to ONNX and check ONNX Runtime against PyTorch", export),
        ("zoo", "list spacepose's own pretrained weights, or rebuild one from its recipe", zoo),
        ("upgrade-checkpoint", "convert a trusted checkpoint of an earlier spacepose to plain data", upgrade),
    ]
    for name, help_text, module in commands:
        command_parser = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(command_parser)
        command_parser.set_defaults(run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    from spacepose.checkpoint import CheckpointError
    from spacepose.train import TrainingError

    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except (DataError, ConfigError, CheckpointError, TrainingError, FileNotFoundError) as exc:
        print(f"spacepose {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"spacepose {args.command}: interrupted", file=sys.stderr)
        return 130
