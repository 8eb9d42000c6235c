"""``spacepose train``: the command line of the training loop, and ``--resume RUN`` from the run folder alone."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from spacepose.cli import common
from spacepose.config import Config, ConfigError, load_config
from spacepose.data.records import DataError

WARM_START_DIR = "warm-start"  # spacepose.train.warm_start.WARM_START_DIR (checked by a test)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default="cpu", help="preset name (cpu, paper, n-ma, fe) or a YAML file")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides, e.g. train.epochs=5")
    common.add_dataset(parser, required=False)
    common.add_out_folder(parser, "the run to create (checkpoints, config, logs)", required=False)
    parser.add_argument("--resume", type=Path, metavar="DIR", help="run folder to continue exactly where it stopped")
    parser.add_argument("--device", default=None, help="cpu, cuda or cuda:N (default: cuda when available)")
    parser.add_argument("--train-split", default="train", help="the split to train on (default train)")
    parser.add_argument("--val-split", default=None,
                        help="the split validated after each epoch (default: val when the dataset has one)")
    common.add_no_progress(parser)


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
    import torch.distributed as dist

    from spacepose.atomic import atomic_write_text
    from spacepose.data import load_dataset
    from spacepose.train.loop import train
    from spacepose.weights.checkpoint import config_of, load_checkpoint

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
    cfg = _keypoints_of(cfg, dataset, given=args.resume is not None or any(
        o.split("=", 1)[0].strip() == "num_keypoints" for o in args.overrides))
    val_split = _val_split(args.val_split, args.train_split, dataset)
    if args.resume is None and int(os.environ.get("RANK", "0")) == 0:
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(run_dir / DATA_RECORD, json.dumps(_data_arguments(args), indent=1))
    result = train(cfg, dataset, run_dir, resume=args.resume is not None, device=args.device,
                   progress=not args.no_progress, train_split=args.train_split, val_split=val_split)
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps({"run_dir": str(result.run_dir), "epochs": result.epochs, "steps": result.steps,
                          "best": result.best_metric, "val": result.last_metrics}, indent=2))
        note = confidence_scale_note(cfg, result.last_metrics)
        if note:
            print(note)
    if dist.is_initialized():
        dist.destroy_process_group()
    return 0


def confidence_scale_note(cfg: Config, val_metrics: dict[str, float]) -> str:
    """A note when the model's typical frame (its validation's median confidence) falls below the
    tracker's absolute sure threshold: tracked, few of its frames would be sure."""
    median = val_metrics.get("confidence_median")
    if cfg.track.confidence_scale != "absolute" or median is None or not median < cfg.track.sure_confidence:
        return ""
    return (f"note: this model's median validation confidence is {median:.2f}, below track.sure_confidence "
            f"{cfg.track.sure_confidence:g}: tracked, most of its frames would not be sure; `spacepose track` "
            "and `spacepose adapt` take track.confidence_scale=validation to read the threshold on its own scale")


def _val_split(requested: str | None, train_split: str, dataset) -> str | None:
    """The split to validate on: the one asked for (ConfigError naming it when the dataset lacks it),
    else ``val`` when the dataset has one, else none."""
    if train_split not in dataset.splits:
        raise ConfigError(f"--train-split {train_split}: {dataset.root} has splits {', '.join(dataset.splits)}")
    if requested is None:
        return "val" if "val" in dataset.splits else None
    if requested not in dataset.splits:
        raise ConfigError(f"--val-split {requested}: {dataset.root} has splits {', '.join(dataset.splits)}")
    return requested


def _keypoints_of(cfg, dataset, given: bool):
    """``cfg`` with the dataset's keypoint count (a user's mesh has its own) unless the count was
    set on the command line or comes from a run being resumed: then ConfigError when they differ."""
    if dataset.num_keypoints == cfg.num_keypoints:
        return cfg
    if given:
        raise ConfigError(f"the dataset has {dataset.num_keypoints} keypoints but num_keypoints = "
                          f"{cfg.num_keypoints}; set num_keypoints={dataset.num_keypoints}")
    from spacepose.config import with_overrides

    print(f"note: num_keypoints = {dataset.num_keypoints}, the dataset's (the preset says {cfg.num_keypoints})")
    return with_overrides(cfg, [f"num_keypoints={dataset.num_keypoints}"])
