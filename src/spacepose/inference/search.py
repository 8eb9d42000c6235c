"""Finding the spacecraft in a frame that no earlier frame places: the whole-image search, and the
rescaling of an unsure crop. Pure functions of a network pass (``Infer``) and ``track.*`` settings.

``Infer(indices, boxes)`` runs the network on the crops of samples ``indices`` centred on ``boxes``
(image px, (xmin, ymin, xmax, ymax)) and gives, per sample, its keypoints (N, 2) image px and
confidences (N,). A search is scored by the mean keypoint confidence of a crop.

The whole-image search (``search_whole_image``): from the whole image the spacecraft is a few px of
the input, so only its most confident keypoints place it, and their box is smaller than the
spacecraft; a crop of the right centre gives its extent at 0.85-1.5x the right size but clips it
below, and the network's confidence peaks near the right size (measured on the demo's frames),
hence ``track.detection_scales`` from 1x up. A frame whose best scale stays under
``track.detection_confidence`` is searched again over half-overlapping tiles of the image, which see
the spacecraft at 2-4x the whole image's resolution. Cost: 1 + len(detection_scales) passes, and
for an unsure frame ~50 more (the tiles of a 4:3 image) plus 2 refinements.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from spacepose.config import TrackConfig
from spacepose.inference.crops import at_least, keypoint_box

Infer = Callable[[list[int], list[np.ndarray]], list[tuple[np.ndarray, np.ndarray]]]
Scored = tuple[float, "np.ndarray | None"]  # (mean confidence, the box of that crop's keypoints)


def mean_confidence(confidence: np.ndarray) -> float:
    return float(np.nan_to_num(confidence).mean())


def scaled_box(box: np.ndarray, scale: float) -> np.ndarray:
    """``box`` (xmin, ymin, xmax, ymax) scaled about its centre."""
    centre, half = (box[:2] + box[2:]) / 2, (box[2:] - box[:2]) / 2 * scale
    return np.concatenate([centre - half, centre + half])


def confident_box(keypoints: np.ndarray, confidence: np.ndarray, enlarge: float) -> np.ndarray | None:
    """Box of the more confident half of the keypoints (at least 4), enlarged by ``enlarge``."""
    finite = np.all(np.isfinite(keypoints), axis=1)
    order = np.argsort(-np.where(finite, np.nan_to_num(confidence), -np.inf), kind="stable")
    keep = order[: max(4, len(order) // 2)]
    keep = keep[finite[keep]]
    if len(keep) < 2:
        return None
    mask = np.zeros(len(keypoints), bool)
    mask[keep] = True
    return keypoint_box(keypoints, np.where(mask, 1.0, 0.0), 0.5, enlarge)


def tiles(width: int, height: int, margin: float, fractions: tuple[float, ...]) -> list[np.ndarray]:
    """Boxes whose crops (``margin`` x box side) are half-overlapping square tiles of the image, of
    sides ``fractions`` of its shorter side."""
    boxes = []
    for fraction in fractions:
        side = fraction * min(width, height)
        for y in np.arange(0.0, max(height - side, 0.0) + 1e-9, side / 2):
            for x in np.arange(0.0, max(width - side, 0.0) + 1e-9, side / 2):
                centre, half = np.array([x + side / 2, y + side / 2]), side / (2 * margin)
                boxes.append(np.concatenate([centre - half, centre + half]))
    return boxes


def best_of(infer: Infer, candidates: dict[int, list[np.ndarray]], smallest: float,
            refine_enlarge: float) -> dict[int, Scored]:
    """For each sample, the crop among its candidate boxes (each grown to at least ``smallest`` px)
    whose keypoints are the most confident: (mean confidence, the box of those keypoints enlarged
    by ``refine_enlarge``); (-1, None) for a sample without candidates. Candidates are run in
    rounds, the k-th candidate of every sample in one batch."""
    indices = list(candidates)
    best: dict[int, Scored] = {i: (-1.0, None) for i in indices}
    for k in range(max((len(c) for c in candidates.values()), default=0)):
        batch = [i for i in indices if k < len(candidates[i])]
        results = infer(batch, [at_least(candidates[i][k], smallest) for i in batch])
        for i, (keypoints, confidence) in zip(batch, results):
            score = mean_confidence(confidence)
            if score > best[i][0]:
                best[i] = (score, keypoint_box(keypoints, confidence, 0.0, refine_enlarge))
    return best


def search_whole_image(infer: Infer, whole: dict[int, np.ndarray], image_size: tuple[int, int], margin: float,
                       smallest: float, track: TrackConfig) -> dict[int, np.ndarray]:
    """The crop box of each sample (module docstring); ``whole``: each sample's whole-image box,
    ``image_size``: (width, height)."""
    indices = list(whole)
    first = dict(whole)
    for i, (keypoints, confidence) in zip(indices, infer(indices, [whole[i] for i in indices])):
        box = confident_box(keypoints, confidence, track.detection_enlarge)
        if box is not None:
            first[i] = box
    best = best_of(infer, {i: [scaled_box(first[i], s) for s in track.detection_scales] for i in indices},
                   smallest, track.refine_enlarge)
    unsure = [i for i in indices if best[i][0] < track.detection_confidence]
    if unsure:
        candidates = tiles(*image_size, margin, track.tile_fractions)
        found = best_of(infer, {i: candidates for i in unsure}, smallest, track.refine_enlarge)
        refined = best_of(infer, {i: [scaled_box(found[i][1], s) for s in (1.0, 1.3)]
                                  for i in unsure if found[i][1] is not None}, smallest, track.refine_enlarge)
        for i in unsure:
            for candidate in (found[i], refined.get(i, (-1.0, None))):
                if candidate[1] is not None and candidate[0] > best[i][0]:
                    best[i] = candidate
    return {i: at_least(best[i][1] if best[i][1] is not None else first[i], smallest) for i in indices}


def rescale_unsure(infer: Infer, boxes: dict[int, np.ndarray], scores: dict[int, float], smallest: float,
                   track: TrackConfig) -> dict[int, np.ndarray]:
    """Samples whose crop from the earlier frames (``boxes``) gave unsure keypoints (``scores``
    below ``track.detection_confidence``) tried at ``track.rescales``: {sample: the box of the more
    confident scale's keypoints} for those where a scale beat the first crop. A detection that
    locked onto part of the spacecraft otherwise stays on that part, its keypoints unsure but
    self-consistent, frame after frame (with against without, crops from the track on the
    cross-dataset long sequences: per-frame E_q 4.47 against 5.41 deg, E_t 0.194 against 0.284 m;
    benchmarks/results/tracking.md). Costs len(rescales) passes per unsure sample."""
    unsure = [i for i in boxes if scores[i] < track.detection_confidence]
    if not unsure:
        return {}
    best = best_of(infer, {i: [scaled_box(boxes[i], s) for s in track.rescales] for i in unsure}, smallest,
                   track.refine_enlarge)
    return {i: at_least(best[i][1], smallest) for i in unsure if best[i][1] is not None and best[i][0] > scores[i]}
