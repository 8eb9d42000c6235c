"""``spacepose compare``: evaluations side by side in the paper's Table 2 layout.

Rows are setups (e.g. MA, N-MA, FE), columns PCK@10, PCK@5, E_t (m), E_R (deg), E_P; the best
value per column is in bold. Each argument is an evaluation folder (holding metrics.json), a
metrics.json file, or a run folder whose ``eval/`` holds one evaluation or several sub-folders.
Row names come from ``--names`` or else from each evaluation's config name.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from spacepose.config import ConfigError
from spacepose.data.records import DataError
from spacepose.reports.tables import best_cells, markdown_table

METRICS_FILE = "metrics.json"


@dataclass(frozen=True)
class Evaluation:
    """One evaluation's metrics.json: where it lives, its setup name and its content."""

    path: Path
    name: str
    data: dict[str, Any]


def find_metrics_files(path: Path) -> list[Path]:
    """The metrics.json files an argument names (see the module docstring); DataError if none."""
    path = Path(path)
    if path.is_file():
        return [path]
    if not path.exists():
        raise DataError(f"{path}: no such file or folder")
    if (path / METRICS_FILE).is_file():
        return [path / METRICS_FILE]
    eval_dir = path / "eval"
    if eval_dir.is_dir():
        if (eval_dir / METRICS_FILE).is_file():
            return [eval_dir / METRICS_FILE]
        found = sorted(p / METRICS_FILE for p in eval_dir.iterdir() if (p / METRICS_FILE).is_file())
        if found:
            return found
    raise DataError(
        f"{path}: found no {METRICS_FILE} (looked in the folder, in eval/ and in eval/*/); "
        "pass an evaluation folder written by `spacepose evaluate`, its metrics.json, or a run folder"
    )


def read_evaluation(path: Path) -> Evaluation:
    """Read one metrics.json written by ``spacepose evaluate``."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: cannot read metrics JSON: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("metrics"), dict):
        raise DataError(f"{path}: not a spacepose metrics.json (expected an object with a 'metrics' object)")
    return Evaluation(path=Path(path), name=str(data.get("setup") or Path(path).parent.name), data=data)


def collect(paths: list[Path], names: list[str] | None = None) -> list[Evaluation]:
    """Every evaluation the arguments name, renamed by ``names`` when given (one per evaluation).

    Duplicate config names get their folder name appended so that rows stay distinguishable.
    """
    evaluations = [read_evaluation(p) for arg in paths for p in find_metrics_files(arg)]
    if names:
        if len(names) != len(evaluations):
            found = ", ".join(str(e.path) for e in evaluations)
            raise ConfigError(f"--names gives {len(names)} names for {len(evaluations)} evaluations ({found})")
        return [Evaluation(e.path, n, e.data) for e, n in zip(evaluations, names)]
    counts: dict[str, int] = {}
    for e in evaluations:
        counts[e.name] = counts.get(e.name, 0) + 1
    return [
        Evaluation(e.path, f"{e.name} ({e.path.parent.name})" if counts[e.name] > 1 else e.name, e.data)
        for e in evaluations
    ]


def comparison_table(evaluations: list[Evaluation], normalisation: str = "pred") -> str:
    """The paper's Table 2 as markdown, best per column in bold, with a line on each row's data."""
    headers = ["Setup", "PCK@10 ↑", "PCK@5 ↑", "E_t (m) ↓", "E_R (deg) ↓", "E_P ↓", "E_R all (deg) ↓", "E_P all ↓"]
    rows = []
    for e in evaluations:
        m = e.data["metrics"]
        rows.append([e.name, m.get(f"pck10_{normalisation}"), m.get(f"pck5_{normalisation}"), m.get("e_t"),
                     m.get("e_q_deg"), m.get("e_pose"), m.get("e_q_deg_all"), m.get("e_pose_all")])
    bold = best_cells(rows, {1: "max", 2: "max", 3: "min", 4: "min", 5: "min", 6: "min", 7: "min"})
    table = markdown_table(headers, rows, digits=[0, 2, 2, 3, 2, 3, 2, 3], bold=bold)
    box = "predicted-keypoint box (the paper)" if normalisation == "pred" else "ground-truth keypoint box"
    lines = [table, f"PCK normalised by the {box}; E_t, E_R, E_P are means over frames with a pose; "
                    "the 'all' columns count every frame, a PnP failure as 180 deg and E_t = ||t||.", ""]
    for e in evaluations:
        d = e.data.get("dataset", {})
        failures = e.data["metrics"].get("pose_failures")
        lines.append(
            f"- {e.name}: {d.get('root', '?')} ({d.get('source', '?')}), split {d.get('split', '?')}, "
            f"{e.data['metrics'].get('frames', '?')} frames, {failures} PnP failures; from {e.path}"
        )
    datasets = {(e.data.get("dataset", {}).get("root"), e.data.get("dataset", {}).get("split")) for e in evaluations}
    if len(datasets) > 1:
        lines += ["", "> **Note.** The rows were evaluated on different data; compare with care."]
    return "\n".join(lines) + "\n"


