"""``spacepose train``: the command line of the training loop, and ``--resume RUN`` from the run folder alone."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import torch.distributed as dist

from spacepose.atomic import atomic_write_text
from spacepose.checkpoint import config_of, load_checkpoint
from spacepose.config import ConfigError, load_config
from spacepose.data.records import DataError
from spacepose.train.loop import train
from spacepose.train.warm_start import WARM_START_DIR


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default="cpu", help="preset name (cpu, paper, n-ma, fe) or a YAML file")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides, e.g. train.epochs=5")
    parser.add_argument("--data", type=Path, help="dataset folder (neutral, SPADES-RGB or SPARK-2024 layout)")
    parser.add_argument("--format", default="auto", help="dataset format: auto, neutral, spades, spark")
    parser.add_argument("--camera", type=Path, help="camera.json overriding the dataset's")
    parser.add_argument("--points", type=Path, help="points.json with the 3D keypoints")
    parser.add_argument("--splits", type=Path, help="folder of split lists ({train,val,test}.txt)")
    parser.add_argument("--out", type=Path, help="run folder to create")
    parser.add_argument("--resume", type=Path, help="run folder to continue exactly where it stopped")
    parser.add_argument("--device", help="cpu or cuda (default: cuda when available)")
    parser.add_argument("--train-split", default="train")
    parser.add_argument("--val-split", default="val")
    parser.add_argument("--no-progress", action="store_true")


DATA_RECORD = "data.json"  # in the run folder: what --data and its options were, for --resume


def _data_arguments(args: argparse.Namespace) -> dict[str, str | None]:
    """The dataset options of a ``spacepose train`` command line, paths made absolute."""
    def absolute(path: Path | None) -> str | None:
        return None if path is None else str(Path(path).resolve())

    return {"data": absolute(args.data), "format": args.format, "camera": absolute(args.camera),
            "points": absolute(args.points), "splits": absolute(args.splits)}


def _resume_data(args: argparse.Namespace, run_dir: Path) -> None:
    """Fill ``args``' dataset options from the run folder's record; a --data given anyway must
    name the same folder (ConfigError otherwise)."""
    path = run_dir / DATA_RECORD
    if not path.exists():
        if args.data is None:
            raise DataError(f"--resume {run_dir}: the run folder has no {DATA_RECORD} (a run of an older spacepose); "
                            "give its --data PATH")
        return
    try:
        recorded = json.loads(path.read_text())
    except ValueError as exc:
        raise DataError(f"{path}: not valid JSON ({exc})") from None
    if args.data is not None and Path(args.data).resolve() != Path(recorded["data"]):
        raise ConfigError(f"--resume {run_dir} trained on {recorded['data']}; --data {args.data} is another folder "
                          "(leave --data out to continue on the run's own data)")
    args.data = Path(recorded["data"])
    args.format = recorded.get("format", args.format)
    for key in ("camera", "points", "splits"):
        if getattr(args, key) is None and recorded.get(key):
            setattr(args, key, Path(recorded[key]))


def run(args: argparse.Namespace) -> int:
    from spacepose.data import load_dataset

    if args.resume is not None:
        _resume_data(args, args.resume)
        if (args.resume / "last.pt").exists():
            state = load_checkpoint(args.resume / "last.pt")
            cfg = config_of(state, args.resume / "last.pt")
        elif (args.resume / WARM_START_DIR / "last.pt").exists() and (args.resume / "config.yaml").exists():
            cfg = load_config(str(args.resume / "config.yaml"))  # stopped during the warm start
        else:
            raise DataError(f"--resume {args.resume}: no last.pt there to resume from")
        run_dir = args.resume
        if args.overrides:
            raise ConfigError("--resume continues the saved config; overrides are not allowed")
    else:
        cfg = load_config(args.config, args.overrides)
        if args.out is None:
            raise ConfigError("--out RUN_DIR is required (or --resume RUN_DIR)")
        run_dir = args.out
        if (run_dir / "last.pt").exists() or (run_dir / WARM_START_DIR / "last.pt").exists():
            raise ConfigError(f"{run_dir} already holds a run; use --resume {run_dir} or another --out")
    if args.data is None:
        raise DataError("--data PATH is required")
    if not args.data.exists():
        raise DataError(f"--data {args.data} does not exist")
    dataset = load_dataset(args.data, format=args.format, camera=args.camera, points=args.points, splits=args.splits,
                           mockup_scale=cfg.data.mockup_scale)
    if dataset.num_keypoints != cfg.num_keypoints:
        raise ConfigError(
            f"the dataset has {dataset.num_keypoints} keypoints but num_keypoints = {cfg.num_keypoints}; "
            f"add num_keypoints={dataset.num_keypoints}"
        )
    val_split = args.val_split if args.val_split in dataset.splits else None
    if args.resume is None and int(os.environ.get("RANK", "0")) == 0:
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(run_dir / DATA_RECORD, json.dumps(_data_arguments(args), indent=1))
    result = train(cfg, dataset, run_dir, resume=args.resume is not None, device=args.device,
                   progress=not args.no_progress, train_split=args.train_split, val_split=val_split)
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps({"run_dir": str(result.run_dir), "epochs": result.epochs, "steps": result.steps,
                          "best": result.best_metric, "val": result.last_metrics}, indent=2))
    if dist.is_initialized():
        dist.destroy_process_group()
    return 0
