"""Where the misses lie: per-sequence errors against the light's direction, per test set.

Reads what ``benchmarks/domain_shift.py`` wrote under ``--out`` (it trains and evaluates nothing):
for one arm, each of its models' per-sequence metrics (``per_sequence.csv`` of an evaluation) on
the in-domain, camera and polygon test sets, joined with the angle between the light and the
camera's back axis (0 deg: lit from behind the camera, 90: from the side, above 90: from behind the
target, the face the camera sees in shadow):

- in-domain and camera (the same scenes, the camera look only changes the camera): the generator's
  Sun, ``sun_angle_deg`` of each sequence in the default data's dataset.json;
- polygons and polygons-hard: the light ``spacepose restyle`` drew, ``light_angle_deg`` in the
  look's dataset.json ("restyle" entry).

Per 30-deg bin: the sequences, and over them the mean of the per-sequence PCK@10 and PCK@5 (%,
predicted-keypoint box) and of the per-sequence mean E_q (deg), for MA and N-MA; and the bin's
share of MA's shortfall on that test set (its sequences' sum of 100 - PCK@10 over the whole set's:
where the missed keypoints are, every sequence counted alike). Then, for the camera look's scenes
in the generator's ``hard`` lighting, MA's per-sequence PCK@10 through the camera minus in-domain,
by the camera's drawn gamma (``x^g``: above 1 darkens the shadows).

    python benchmarks/shift_by_light.py --out runs/shift-cal --seeds 0 1 --arm mix+aug+colour+zoo-exposure80+sigma1+crop80
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

TEST_SETS = ("in-domain", "camera", "polygons", "polygons-hard")
BIN_EDGES = (0.0, 30.0, 60.0, 90.0, 120.0, 150.0, 180.0)
MODELS = ("ma", "n-ma")
GAMMA_EDGES = (0.7, 0.9, 1.1, 1.4)


def light_angles(seed_dir: Path, test_set: str) -> dict[str, float]:
    """{sequence: light angle from the camera's back axis (deg)} of one test set of a seed."""
    if test_set in ("in-domain", "camera"):
        info = json.loads((seed_dir / "default" / "data" / "dataset.json").read_text())
        return {name: float(entry["sun_angle_deg"]) for name, entry in info["sequences"].items()}
    info = json.loads((seed_dir / "looks" / test_set / "dataset.json").read_text())
    return {name: float(entry["light_angle_deg"]) for name, entry in info["restyle"]["sequences"].items()}


def read_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def binned(rows: list[dict[str, str]], angles: dict[str, float]) -> list[dict]:
    """Per bin of ``BIN_EDGES`` holding sequences: lo, hi, n, the means of pck10, pck5, e_q and the
    bin's share of the rows' shortfall (sum of 100 - pck10)."""
    angle = np.array([angles[r["sequence"]] for r in rows])
    values = {key: np.array([float(r[column]) for r in rows])
              for key, column in (("pck10", "pck10_pred"), ("pck5", "pck5_pred"), ("e_q", "e_q_deg"))}
    missed = 100.0 - values["pck10"]
    out = []
    for lo, hi in zip(BIN_EDGES[:-1], BIN_EDGES[1:]):
        inside = (angle >= lo) & (angle < hi)
        if inside.any():
            # nanmean: a sequence whose every pose failed has no E_q
            out.append({"lo": lo, "hi": hi, "n": int(inside.sum()),
                        "shortfall": float(missed[inside].sum() / max(missed.sum(), 1e-9)),
                        **{key: float(np.nanmean(v[inside])) for key, v in values.items()}})
    return out


def markdown(out: Path, seeds: list[int], arm: str) -> str:
    """The light-direction table: a row per seed, test set and bin holding sequences."""
    lines = ["| seed | test set | light angle (deg) | sequences | MA PCK@10 / PCK@5 / E_q | N-MA PCK@10 / PCK@5 / E_q "
             "| share of MA's shortfall |", "|---|---|---|---|---|---|---|"]
    for seed in seeds:
        seed_dir = out / f"seed{seed}"
        for test_set in TEST_SETS:
            angles = light_angles(seed_dir, test_set)
            per_model = {}
            for model in MODELS:
                path = seed_dir / "arms" / arm / "eval" / model / test_set / "per_sequence.csv"
                if path.exists():
                    per_model[model] = {(b["lo"], b["hi"]): b for b in binned(read_rows(path), angles)}
            bins = sorted({key for model_bins in per_model.values() for key in model_bins})
            for key in bins:
                cells = [f"{b['pck10']:.1f} / {b['pck5']:.1f} / {b['e_q']:.1f}" if (b := per_model.get(m, {}).get(key))
                         else "-" for m in MODELS]
                count = next(per_model[m][key]["n"] for m in MODELS if key in per_model.get(m, {}))
                share = f"{100 * per_model['ma'][key]['shortfall']:.0f} %" if key in per_model.get("ma", {}) else "-"
                lines.append(f"| {seed} | {test_set} | {key[0]:.0f}-{key[1]:.0f} | {count} | " + " | ".join(cells)
                             + f" | {share} |")
    return "\n".join(lines)


def per_sequence_pck10(path: Path) -> dict[str, float]:
    return {r["sequence"]: float(r["pck10_pred"]) for r in read_rows(path)}


def camera_gamma_markdown(out: Path, seeds: list[int], arm: str) -> str:
    """MA's PCK@10 drop through the camera against in-domain, hard-lit scenes, by the camera's gamma."""
    lines = ["| seed | camera gamma | hard-lit sequences | MA PCK@10 through the camera - in-domain (points) |",
             "|---|---|---|---|"]
    for seed in seeds:
        seed_dir = out / f"seed{seed}"
        scenes = json.loads((seed_dir / "default" / "data" / "dataset.json").read_text())["sequences"]
        draws = json.loads((seed_dir / "looks" / "camera" / "dataset.json").read_text())["restyle"]["sequences"]
        evaluations = seed_dir / "arms" / arm / "eval" / "ma"
        if not (evaluations / "camera" / "per_sequence.csv").exists():
            continue
        camera = per_sequence_pck10(evaluations / "camera" / "per_sequence.csv")
        in_domain = per_sequence_pck10(evaluations / "in-domain" / "per_sequence.csv")
        hard = [name for name in camera if scenes[name]["lighting"] == "hard"]
        gamma = np.array([draws[name]["gamma"] for name in hard])
        drop = np.array([camera[name] - in_domain[name] for name in hard])
        for lo, hi in zip(GAMMA_EDGES[:-1], GAMMA_EDGES[1:]):
            inside = (gamma >= lo) & (gamma < hi) if hi < GAMMA_EDGES[-1] else (gamma >= lo)
            if inside.any():
                lines.append(f"| {seed} | {lo:.1f}-{hi:.1f} | {int(inside.sum())} | {drop[inside].mean():+.1f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="benchmarks/domain_shift.py's --out")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--arm", required=True)
    args = parser.parse_args(argv)
    print(markdown(args.out, args.seeds, args.arm))
    print()
    print(camera_gamma_markdown(args.out, args.seeds, args.arm))
    return 0


if __name__ == "__main__":
    sys.exit(main())
