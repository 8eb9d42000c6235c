"""Rebuilding a zoo entry from its recipe (``spacepose zoo reproduce``).

    spacepose zoo reproduce cpu-single-frame --out runs/zoo   # generate, train, evaluate, package

``reproduce`` writes ``OUT/data`` (the recipe's generator plan), ``OUT/run`` (``spacepose train``
with the recipe's overrides), ``OUT/eval`` (``spacepose evaluate`` of the run's checkpoint that the
recipe ships, best.pt or last.pt, on the data's test split) and ``OUT/NAME.safetensors`` (the
weights with their recipe and held-out metrics as metadata, the form shipped in the package); it
prints the new file's SHA-256 and its held-out metrics beside the shipped entry's. Bit-identical
files need the same machine and thread count; the metrics agree within run-to-run noise elsewhere.
"""

from __future__ import annotations

import json
from pathlib import Path

from spacepose.weights.zoo import ZooEntry, file_sha256

HEADLINE_METRICS = ("pck10_pred", "pck5_pred", "e_t", "e_q_deg", "e_q_deg_median", "e_pose")

def package_weights(entry: ZooEntry, checkpoint: Path, metrics: dict[str, float], out: Path) -> str:
    """Write ``checkpoint``'s model as the zoo file ``out`` (config, recipe, metrics as metadata);
    returns its SHA-256."""
    import dataclasses

    from safetensors.torch import save_file

    from spacepose import __version__
    from spacepose.atomic import atomic_output
    from spacepose.weights.checkpoint import load_checkpoint

    state = load_checkpoint(checkpoint)
    tensors = {k: v.detach().cpu().contiguous() for k, v in state["model"].items()}
    zoo_info = {"name": entry.name, "recipe": dataclasses.asdict(entry.recipe), "held_out": metrics,
                "step": state.get("step"), "spacepose": __version__}
    metadata = {"config": json.dumps(state["config"]), "zoo": json.dumps(zoo_info)}
    with atomic_output(out) as tmp:
        save_file(tensors, str(tmp), metadata=metadata)
    return file_sha256(out)


def reproduce(entry: ZooEntry, out: Path, progress: bool = True) -> dict[str, float]:
    """Run ``entry``'s recipe into ``out``; returns the held-out metrics of the new weights."""
    import torch

    from spacepose.config import load_config
    from spacepose.data import load_dataset
    from spacepose.models.loading import load_model
    from spacepose.pipeline.evaluate import evaluate_model
    from spacepose.synthetic.writer import GeneratorOptions, generate_dataset
    from spacepose.train import train

    options = GeneratorOptions(**entry.recipe.generate, overwrite=True)
    data = out / "data"
    if not (data / "dataset.json").exists():
        generate_dataset(data, options, progress=progress)
    dataset = load_dataset(data)
    cfg = load_config(entry.recipe.preset, list(entry.recipe.overrides))
    run_dir = out / "run"
    train(cfg, dataset, run_dir, resume=(run_dir / "last.pt").exists(), progress=progress)
    shipped_checkpoint = run_dir / f"{entry.recipe.checkpoint}.pt"
    model, model_cfg = load_model(shipped_checkpoint)
    report = evaluate_model(model, model_cfg, dataset, "test", out / "eval", device=torch.device("cpu"),
                            info={"checkpoint": str(shipped_checkpoint), "setup": entry.name}, progress=progress)
    metrics = {k: float(report["metrics"][k]) for k in HEADLINE_METRICS}
    packaged = out / Path(entry.filename).name
    sha = package_weights(entry, shipped_checkpoint, metrics, packaged)
    print(f"zoo:{entry.name}: wrote {packaged} (sha256 {sha})")
    for key in HEADLINE_METRICS:
        shipped = entry.held_out.get(key)
        print(f"  {key:16s} new {metrics[key]:8.3f}   shipped {shipped if shipped is not None else float('nan'):8.3f}")
    return metrics


