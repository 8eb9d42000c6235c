"""The ``spacepose`` command: one thin module per subcommand (parse its flags, call the library,
print), listed here in pipeline order so that ``spacepose --help`` shows the whole pipeline.

Every flag a subcommand shares with another is defined once (``cli.common``) and means the same
everywhere (the README's command reference has the table). Parsing imports no torch: a
subcommand's heavy dependencies load only when it runs.

Errors that users can cause (bad data, a bad config or flag, missing files or weights, an optional
extra not installed) are raised as one of ``USER_ERRORS`` and printed as one line naming the file,
key or flag and what was expected, with exit status 2, never as a traceback.
"""

from __future__ import annotations

import argparse
import sys

from spacepose.cli import (
    adapt,
    compare,
    config,
    demo,
    evaluate,
    export,
    generate,
    predict,
    restyle,
    track,
    train,
    upgrade_checkpoint,
    validate_data,
    zoo,
)

COMMANDS = (
    ("config", "print a preset's resolved configuration, each value with its source", config),
    ("generate", "write a synthetic sequence dataset: the built-in Proba-2-like model or your own mesh", generate),
    ("restyle", "redraw a dataset's images in a look the generator never draws (same scenes, same labels)", restyle),
    ("validate-data", "check a dataset folder and report its contents", validate_data),
    ("train", "train a keypoint network", train),
    ("evaluate", "evaluate a checkpoint on a labelled split and write a report", evaluate),
    ("predict", "predict poses for unlabelled image sequences", predict),
    ("track", "track poses over image sequences: per-frame PnP filtered on SE(3), look-alike hypotheses", track),
    ("adapt", "adapt a model to your own unlabelled footage: self-training through the tracker, or tta", adapt),
    ("compare", "compare evaluations side by side (the paper's Table 2)", compare),
    ("demo", "generate data, fine-tune MA and N-MA from the zoo on the CPU, evaluate and compare", demo),
    ("export", "export a checkpoint to ONNX and check ONNX Runtime against PyTorch", export),
    ("zoo", "list spacepose's own pretrained weights, or rebuild one from its recipe", zoo),
    ("upgrade-checkpoint", "convert a trusted checkpoint of an earlier spacepose to plain data", upgrade_checkpoint),
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="spacepose", description="Motion-aware monocular 6-DoF spacecraft pose estimation."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, help_text, module in COMMANDS:
        command_parser = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(command_parser)
        command_parser.set_defaults(run=module.run)
    return parser


def user_errors() -> tuple[type[BaseException], ...]:
    """The exception types a user's input can cause; each carries a message naming what was wrong
    (``ExportError`` includes ``MissingExportExtra``: onnx or onnxruntime not installed)."""
    from spacepose.config import ConfigError
    from spacepose.data.records import DataError
    from spacepose.models.onnx import ExportError
    from spacepose.train import TrainingError
    from spacepose.weights import WeightsError
    from spacepose.weights.checkpoint import CheckpointError

    return (DataError, ConfigError, CheckpointError, WeightsError, TrainingError, ExportError, FileNotFoundError)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except user_errors() as exc:
        print(f"spacepose {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"spacepose {args.command}: interrupted", file=sys.stderr)
        return 130


def _one_line(exc: BaseException) -> str:
    """The exception's message on one line (a multi-line message's lines joined with "; ")."""
    text = str(exc) or type(exc).__name__
    return "; ".join(line.strip() for line in text.splitlines() if line.strip())
