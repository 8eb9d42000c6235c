"""How much a motion-aware model reads from its flow: one test split evaluated with the flow changed.

    python benchmarks/flow_reliance.py --out runs/flow-reliance \
        --model arm-ma=runs/shift/seed0/arms/X/ma/best.pt \
        --set in-domain=runs/shift/seed0/default/data \
        --set polygons=runs/shift/seed0/looks/polygons,runs/shift/seed0/default/data
    python benchmarks/flow_reliance.py --out runs/flow-reliance --table
    python benchmarks/flow_reliance.py --out runs/flow-reliance --displacements runs/shift/seed0/default/data

Each motion-aware model (``--model NAME=CHECKPOINT``) is evaluated on each test set (``--set
NAME=DATA[,FLOW_DATA]``) as ``pipeline.evaluate`` evaluates (annotated boxes, its config's test-time
turns), with the flow it is handed changed:

- ``own``: the model's own estimator on the images (what every evaluation does);
- ``zero``: no motion at all (every flow vector 0);
- ``swapped``: the neighbours' flows exchanged (t -> t-g handed as t -> t+g and back): motion of the
  right size in the wrong direction;
- ``clean``: only for a set that names FLOW_DATA, the same scenes in another look (same labels and
  boxes, checked): the flow estimated on those images, e.g. the generator's own look for a restyled
  split: what the model reads with the motion a cleaner image gives.

A model that reads its motion loses accuracy on ``zero``; equal numbers mean the motion branch is
not used. Besides the evaluation's files, each variant writes ``maps.json``: the weighted mean
squared error of the final map and of the neighbours' motion-aware maps against the split's targets
(the checkpoint's own heatmap law, one view of each crop), which shows whether the motion-aware
maps read the flow even where the keypoints do not move. Resumable (a variant with both files is
kept). The tables: PCK@10 / PCK@5 (%, predicted-keypoint box) / mean E_q (deg), then the final
and motion-aware maps' errors (x 1e4), per model, set and variant. ``--displacements DATA``
prints how far the keypoints of DATA's split move between t and its neighbours, in heatmap px of a
preset's crops, against the heatmap law's threshold (below it a motion-aware map is drawn circular).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

VARIANTS = ("own", "zero", "swapped", "clean")
METRICS = ("pck10_pred", "pck5_pred", "e_q_deg")


def changed_flow(model: torch.nn.Module, batch: dict, variant: str, clean_batch: dict | None) -> torch.Tensor:
    """The flow (B, K, 2, H, W) handed to ``model`` for ``batch`` under ``variant`` (module docstring)."""
    if variant == "clean":
        if clean_batch is None or not torch.equal(batch["affine"], clean_batch["affine"]):
            raise ValueError("the flow set's frames do not match the test set's (another scene or box)")
        return model.compute_flow(clean_batch["images"])
    flow = model.compute_flow(batch["images"])
    if variant == "zero":
        return torch.zeros_like(flow)
    if variant == "swapped":
        return flow.flip(1)
    if variant == "own":
        return flow
    raise ValueError(f"unknown variant {variant!r}; expected one of {', '.join(VARIANTS)}")


def map_errors(model: torch.nn.Module, batches, flow_of) -> dict[str, float]:
    """Weighted mean squared error of the final (slot t) and the motion-aware maps (the other
    slots) against a loader's targets, each batch's flow from ``flow_of``; one view of each crop."""
    totals = {"final_mse": 0.0, "motion_mse": 0.0}
    count = 0
    target = model.target_slot
    neighbours = list(model.neighbour_slots)
    with torch.inference_mode():
        for batch in batches:
            outputs = model(batch["images"], flow=flow_of(batch))
            maps, weights = batch["heatmaps"].float(), batch["weights"].float()[..., None, None]
            final_error = (outputs["final"] - maps[:, target]) ** 2 * weights[:, target]
            motion_error = (outputs["motion"] - maps[:, neighbours]) ** 2 * weights[:, neighbours]
            totals["final_mse"] += final_error.mean().item() * len(maps)
            totals["motion_mse"] += motion_error.mean().item() * len(maps)
            count += len(maps)
    return {key: value / max(count, 1) for key, value in totals.items()}


class Variant:
    """One (model, set, variant): the checkpoint's model and config, the set's loader, and the flow
    each pass over that loader hands the model (``flow_source``)."""

    def __init__(self, checkpoint: str, data: Path, flow_data: Path | None, variant: str, split: str) -> None:
        from spacepose.data import load_dataset
        from spacepose.inference.annotated import annotated_loader
        from spacepose.inference.options import inference_config, model_for_inference

        model, cfg, self.device = model_for_inference(checkpoint, "cpu")
        if not getattr(model, "uses_flow", False):
            raise SystemExit(f"{checkpoint}: a single-frame model has no flow to change")
        self.model, self.cfg = model, inference_config(cfg)
        self.checkpoint, self.variant, self.split = checkpoint, variant, split
        self.dataset = load_dataset(data, mockup_scale=cfg.data.mockup_scale)
        self.loader = annotated_loader(self.cfg, self.dataset, split, self.device, with_flow=False, workers=0)
        self.flow_set = load_dataset(flow_data, mockup_scale=cfg.data.mockup_scale) if variant == "clean" else None

    def flow_source(self):
        """flow_of for one pass over the loader (the clean set's batches follow the test set's)."""
        from spacepose.inference.annotated import annotated_loader

        clean = None
        if self.flow_set is not None:
            clean = iter(annotated_loader(self.cfg, self.flow_set, self.split, self.device, with_flow=False, workers=0))
        return lambda batch: changed_flow(self.model, batch, self.variant, next(clean) if clean is not None else None)

    def write_metrics(self, out: Path) -> None:
        """The evaluation's files (metrics.json and the rest) into ``out``."""
        from spacepose.inference.annotated import predict_annotated
        from spacepose.metrics import DISTANCE_EDGES
        from spacepose.reports.evaluation import write_evaluation

        predictions = predict_annotated(self.model, self.loader, self.cfg, self.dataset, self.split, self.device,
                                        progress=False, flow_of=self.flow_source())
        info = {"checkpoint": self.checkpoint, "setup": f"flow {self.variant}"}
        write_evaluation(out, predictions, self.dataset, self.split, self.cfg, info, 0, DISTANCE_EDGES)

    def write_map_errors(self, out: Path) -> None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "maps.json").write_text(json.dumps(map_errors(self.model, self.loader, self.flow_source()), indent=2))


def displacements(cfg, dataset, split: str) -> np.ndarray:
    """Every labelled keypoint's displacement from t to each neighbour, in heatmap px, within t's
    un-augmented crop: the ``m`` of the motion-aware heatmap law (``spacepose.heatmaps``)."""
    from spacepose.data.crop import image_to_crop
    from spacepose.data.samples import TripletDataset, frame_keypoints

    samples = TripletDataset(dataset, split, cfg, train=False)
    found = []
    for index, triplet in enumerate(samples.triplets):
        frames = samples.sequences[triplet.sequence_index].frames
        affine = samples.base_affine(index)
        crop = [image_to_crop(frame_keypoints(frames[i], dataset)[0], affine) for i in triplet.frames]
        target = crop[triplet.target_slot]
        for slot, keypoints in enumerate(crop):
            if slot != triplet.target_slot:
                found.append(np.linalg.norm(keypoints - target, axis=1) / cfg.data.heatmap.stride)
    values = np.concatenate(found) if found else np.zeros(0)
    return values[np.isfinite(values)]


def print_displacements(data: Path, preset: str, split: str) -> None:
    from spacepose.config import load_config
    from spacepose.data import load_dataset
    from spacepose.inference.options import inference_config

    cfg = inference_config(load_config(preset, []))
    law = cfg.data.heatmap
    m = displacements(cfg, load_dataset(data), split)
    p10, p50, p90 = np.percentile(m, [10, 50, 90]) if len(m) else (np.nan,) * 3
    print(f"{data} ({split}, {cfg.data.input_size[0]} x {cfg.data.input_size[1]} crops, {len(m)} keypoint "
          f"displacements t -> neighbour): p10 {p10:.2f} / p50 {p50:.2f} / p90 {p90:.2f} heatmap px; "
          f"{100 * np.mean(m >= law.motion_threshold):.0f} % at or above the law's threshold ({law.motion_threshold} px),"
          f" {100 * np.mean(m >= 0.25):.0f} % at or above 0.25 px")


def named(pairs: list[str], what: str) -> dict[str, str]:
    out = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or not name or not value:
            raise SystemExit(f"{what} {pair!r}: expected NAME=VALUE")
        out[name] = value
    return out


def metrics_cell(variant_dir: Path) -> str:
    path = variant_dir / "metrics.json"
    if not path.exists():
        return "-"
    m = json.loads(path.read_text())["metrics"]
    return " / ".join(f"{m[k]:.2f}" for k in METRICS)


def maps_cell(variant_dir: Path) -> str:
    path = variant_dir / "maps.json"
    if not path.exists():
        return "-"
    m = json.loads(path.read_text())
    return f"{m['final_mse'] * 1e4:.1f} / {m['motion_mse'] * 1e4:.1f}"


def print_table(root: Path) -> None:
    for title, cell in (("PCK@10 / PCK@5 / mean E_q", metrics_cell), ("map error x 1e4, final / motion-aware", maps_cell)):
        print(f"\n{title}\n\n| model | test set | " + " | ".join(VARIANTS) + " |")
        print("|---|---|" + "---|" * len(VARIANTS))
        for model_dir in sorted(p for p in root.iterdir() if p.is_dir()):
            for set_dir in sorted(p for p in model_dir.iterdir() if p.is_dir()):
                cells = [cell(set_dir / variant) for variant in VARIANTS]
                print(f"| {model_dir.name} | {set_dir.name} | " + " | ".join(cells) + " |")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--model", action="append", default=[], metavar="NAME=CHECKPOINT")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=DATA[,FLOW_DATA]")
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--split", default="test")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--table", action="store_true", help="only print the table of what is there")
    parser.add_argument("--displacements", type=Path, metavar="DATA",
                        help="only print how far DATA's keypoints move in g frames, in heatmap px of --preset's crops")
    parser.add_argument("--preset", default="cpu", help="the crops and heatmap law of --displacements (default cpu)")
    args = parser.parse_args(argv)
    if args.displacements is not None:
        print_displacements(args.displacements, args.preset, args.split)
        return
    if not args.table:
        torch.set_num_threads(args.threads)
        sets = {name: value.split(",") for name, value in named(args.set, "--set").items()}
        for model_name, checkpoint in named(args.model, "--model").items():
            for set_name, folders in sets.items():
                for variant in args.variants:
                    if variant == "clean" and len(folders) < 2:
                        continue
                    out = args.out / model_name / set_name / variant
                    missing = [name for name in ("metrics.json", "maps.json") if not (out / name).exists()]
                    if not missing:
                        continue
                    flow_data = Path(folders[1]) if len(folders) > 1 else None
                    run = Variant(checkpoint, Path(folders[0]), flow_data, variant, args.split)
                    if "metrics.json" in missing:
                        run.write_metrics(out)
                    if "maps.json" in missing:
                        run.write_map_errors(out)
                    print(f"{model_name} {set_name} {variant}: done", file=sys.stderr)
    print_table(args.out)


if __name__ == "__main__":
    main()
