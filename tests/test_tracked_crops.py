"""Crops from the previous frames: an unsure crop of the wrong scale is tried again at other scales,
and a run of frames nothing places is searched for once, not on every frame."""

from __future__ import annotations

import numpy as np

from spacepose.config import Config, TrackConfig
from spacepose.inference import search

SPACECRAFT = np.array([[140.0, 90], [260, 90], [140, 210], [260, 210], [200, 150], [170, 120], [230, 180], [200, 100]])


def scale_sensitive_network(calls: list[int] | None = None):
    """A stand-in network pass (``search.Infer``): confident only on a crop that holds most of the
    spacecraft (120 px); a smaller crop pulls the keypoints inside itself, self-consistent and unsure."""

    def infer(indices, boxes):
        if calls is not None:
            calls.append(len(indices))
        results = []
        for box in boxes:
            whole = min(box[2] - box[0], box[3] - box[1]) >= 100.0
            results.append((np.clip(SPACECRAFT, box[:2], box[2:]), np.full(8, 0.95 if whole else 0.62)))
        return results

    return infer


def test_an_unsure_crop_of_part_of_the_spacecraft_grows_to_all_of_it() -> None:
    track = TrackConfig()
    infer = scale_sensitive_network()
    first = np.array([167.0, 117, 233, 183])  # 66 px around the centre
    (keypoints, confidence), = infer([0], [first])
    assert confidence.mean() < track.detection_confidence
    better = search.rescale_unsure(infer, {0: first}, {0: float(confidence.mean())}, 48.0, track)
    box = better[0]
    assert box[2] - box[0] > 110.0  # 1.6 x 66 px, then the box of its keypoints with headroom
    (keypoints, confidence), = infer([0], [box])
    assert confidence.mean() == 0.95 and np.ptp(keypoints[:, 0]) > 100.0  # the keypoints spread again


def test_a_confident_crop_or_a_rescale_that_does_not_help_is_kept() -> None:
    track = TrackConfig()
    infer = scale_sensitive_network()
    assert search.rescale_unsure(infer, {0: np.array([130.0, 80, 270, 220])}, {0: 0.95}, 48.0, track) == {}
    tiny = np.array([180.0, 130, 220, 170])  # even 1.6x stays unsure: nothing beats the first crop
    assert search.rescale_unsure(infer, {0: tiny}, {0: 0.62}, 48.0, track) == {}


def test_the_whole_image_search_of_an_unsure_frame_has_a_known_cost() -> None:
    """1 whole-image pass, one per detection scale, one per tile, two refinements: what the budget of
    an unsure run (search once, then a few passes a frame) is measured against."""
    track = TrackConfig(detection_confidence=0.99)  # never sure: the tiles are searched
    calls: list[int] = []
    boxes = search.search_whole_image(scale_sensitive_network(calls), {0: np.array([-40.0, -40, 360, 280])},
                                      (320, 240), 1.2, 48.0, track)
    expected_tiles = len(search.tiles(320, 240, 1.2, track.tile_fractions))
    assert sum(calls) == 1 + len(track.detection_scales) + expected_tiles + 2
    assert boxes[0][2] - boxes[0][0] >= 48.0


def test_config_holds_the_search_constants() -> None:
    cfg = Config()
    assert cfg.track.detection_scales == (1.0, 1.6, 2.5, 4.0) and cfg.track.rescales == (0.7, 1.6)
    assert cfg.track.search_every >= 1
