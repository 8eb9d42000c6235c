"""Which ``mockup_scale`` convention fits a dataset: ``spacepose validate-data``'s keypoint-scale check.

points.json stores keypoints with a ``mockup_scale_ratio`` r; metres are ``keypoints * r``
("multiply", what the public SPADES code implies) or ``keypoints / r`` ("divide"). The two differ
by r^2. PnP hides the difference (a pose of the right scale still comes out), but crops built from
projected keypoints (SPADES has no boxes) get the wrong size, so the data should decide:

- with stored 2D keypoints (``kp{i}_u/v`` columns or a COCO-style ``keypoints`` column), the
  convention whose projection under the labelled poses reproduces them within
  ``STORED_FIT_PX`` (mean image px) fits;
- without, the convention whose projected keypoints lie inside the image for at least
  ``FIT_INSIDE`` of them fits (a spacecraft the dataset was filmed around stays in view). A
  convention that makes the keypoints r^2 times smaller may fit too: then the images alone cannot
  tell, and the report says so.

Every number is over the labelled frames of every split (at most ``MAX_FRAMES``, spread evenly).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spacepose.data.records import (
    MOCKUP_SCALES,
    Dataset,
    Frame,
    file_keypoints,
    metric_keypoints,
)
from spacepose.geometry import project_points, transform_points

FIT_INSIDE = 0.95  # share of projected keypoints inside the image for a convention to fit
STORED_FIT_PX = 3.0  # mean distance (image px) to stored 2D keypoints for a convention to fit
MAX_FRAMES = 5000  # labelled frames examined, spread evenly over the dataset


@dataclass(frozen=True)
class ConventionFit:
    """How one convention's metric keypoints fit the data.

    inside: share of projected keypoints in front of the camera and inside the image; box_share:
    median over frames of the projected keypoint box's larger side over the image's matching side;
    stored_px: mean distance (image px) to the stored 2D keypoints, None without them.
    """

    convention: str
    inside: float
    box_share: float
    stored_px: float | None

    @property
    def fits(self) -> bool:
        if self.stored_px is not None:
            return self.stored_px <= STORED_FIT_PX
        return self.inside >= FIT_INSIDE and self.box_share <= 1.0


def _spread(frames: list[Frame], limit: int) -> list[Frame]:
    if len(frames) <= limit:
        return frames
    return [frames[i] for i in np.unique(np.linspace(0, len(frames) - 1, limit).round().astype(int))]


def _fit(convention: str, points: np.ndarray, frames: list[Frame], dataset: Dataset) -> ConventionFit:
    """Project ``points`` (N, 3) metres with every frame's pose and measure the fit."""
    cam = dataset.camera
    q = np.stack([np.asarray(f.q, dtype=np.float64) for f in frames])
    t = np.stack([np.asarray(f.t, dtype=np.float64) for f in frames])
    depth = transform_points(q, t, points)[..., 2]  # (F, N)
    with np.errstate(invalid="ignore", divide="ignore"):
        uv = project_points(q, t, points, cam.K, cam.dist)  # (F, N, 2)
        inside = (depth > 0) & (uv[..., 0] >= -0.5) & (uv[..., 0] <= cam.width - 0.5)
        inside &= (uv[..., 1] >= -0.5) & (uv[..., 1] <= cam.height - 0.5)
        extent = np.nanmax(uv, axis=1) - np.nanmin(uv, axis=1)  # (F, 2)
    share = np.maximum(extent[:, 0] / cam.width, extent[:, 1] / cam.height)
    share = np.where(np.all(depth > 0, axis=1), share, np.inf)  # a point behind the camera: no box
    return ConventionFit(convention, float(inside.mean()), float(np.median(share)), _stored_px(uv, frames))


def _stored_px(uv: np.ndarray, frames: list[Frame]) -> float | None:
    """Mean distance of projected (F, N, 2) to the stored finite 2D keypoints, None without any."""
    errors = []
    for projected, frame in zip(uv, frames):
        if frame.keypoints_2d is None:
            continue
        stored = np.asarray(frame.keypoints_2d, dtype=np.float64)
        if stored.shape != projected.shape:
            continue  # validate-data reports the count mismatch itself
        finite = np.all(np.isfinite(stored), axis=1)
        errors.append(np.linalg.norm(stored[finite] - projected[finite], axis=1))
    errors = [e for e in errors if e.size]
    return float(np.concatenate(errors).mean()) if errors else None


def compare_conventions(dataset: Dataset) -> dict | None:
    """Both conventions' fit over the dataset's labelled frames (module docstring).

    Returns None when no frame is labelled, else a JSON-serialisable dict: ratio, used (the
    convention the dataset was read with), evidence ("stored 2D keypoints", "image bounds" or
    "ratio 1": both conventions then give the same keypoints), per convention its ``ConventionFit``
    numbers, and ``fits``: the conventions that fit.
    """
    frames = [f for seqs in dataset.splits.values() for s in seqs for f in s.frames if f.has_pose]
    if not frames:
        return None
    ratio = dataset.mockup_scale_ratio
    out: dict = {"ratio": ratio, "used": dataset.mockup_scale}
    if ratio == 1.0:
        return {**out, "evidence": "ratio 1", "conventions": {}, "fits": list(MOCKUP_SCALES)}
    frames = _spread(frames, MAX_FRAMES)
    raw = file_keypoints(dataset.keypoints_3d, ratio, dataset.mockup_scale)
    fits = [_fit(c, metric_keypoints(raw, ratio, c), frames, dataset) for c in MOCKUP_SCALES]
    stored = any(f.stored_px is not None for f in fits)
    return {
        **out,
        "evidence": "stored 2D keypoints" if stored else "image bounds",
        "conventions": {f.convention: {"inside": f.inside, "box_share": f.box_share, "stored_px": f.stored_px}
                        for f in fits},
        "fits": [f.convention for f in fits if f.fits],
    }


def scale_problem(result: dict | None, points_name: str = "points.json") -> str | None:
    """A problem line when the convention in use misfits while the other fits, or neither fits;
    None otherwise (both fitting is not a problem: the data cannot tell)."""
    if result is None or result["evidence"] == "ratio 1":
        return None
    used, fits = result["used"], result["fits"]
    other = next(c for c in MOCKUP_SCALES if c != used)
    numbers = result["conventions"]
    if fits == [other]:
        return (f"{points_name}: mockup_scale_ratio {result['ratio']:g} read with mockup scale '{used}' misfits the "
                f"data ({_evidence(numbers[used])}) where '{other}' fits ({_evidence(numbers[other])}); "
                f"use --mockup-scale {other} (config: data.mockup_scale={other})")
    if not fits:
        return (f"{points_name}: neither mockup scale fits the data ('{used}': {_evidence(numbers[used])}; "
                f"'{other}': {_evidence(numbers[other])}); check points.json, camera.json and the poses")
    return None


def _evidence(numbers: dict) -> str:
    if numbers["stored_px"] is not None:
        return f"stored 2D keypoints {numbers['stored_px']:.2f} px away"
    return f"{100 * numbers['inside']:.1f} % of keypoints inside the image, box {100 * numbers['box_share']:.0f} % of it"


def format_scale(result: dict | None) -> list[str]:
    """The report lines of ``compare_conventions``'s result (none without labelled frames)."""
    if result is None:
        return []
    ratio, used = result["ratio"], result["used"]
    rule = f"keypoints x {ratio:g}" if used == "multiply" else f"keypoints / {ratio:g}"
    lines = [f"keypoint scale: points.json mockup_scale_ratio {ratio:g}, read as {rule} ({used})"]
    if result["evidence"] == "ratio 1":
        return [lines[0] + "; both conventions agree at ratio 1"]
    for convention, numbers in result["conventions"].items():
        lines.append(f"  {convention}: {_evidence(numbers)}")
    fits = result["fits"]
    if len(fits) == 1:
        verdict = "the one in use" if fits[0] == used else f"not the one in use: pass --mockup-scale {fits[0]}"
        lines.append(f"  fits ({result['evidence']}): {fits[0]} ({verdict})")
    elif fits:
        lines.append(f"  fits ({result['evidence']}): both; the images alone cannot tell (store 2D keypoints to decide)")
    else:
        lines.append(f"  fits ({result['evidence']}): neither")
    return lines
