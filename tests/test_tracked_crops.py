"""Crops from the previous frames: an unsure crop of the wrong scale is tried again at other scales."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import torch

from spacepose.config import Config
from spacepose.inference.tracked import DETECTION_CONFIDENCE, _TrackedRun

SPACECRAFT = np.array([[140.0, 90], [260, 90], [140, 210], [260, 210], [200, 150], [170, 120], [230, 180], [200, 100]])


class ScaleSensitiveRun(_TrackedRun):
    """A stand-in network: confident only on a crop that holds most of the spacecraft (120 px);
    a smaller crop pulls the keypoints inside itself, self-consistent and unsure."""

    def infer(self, indices):
        results = []
        for i in indices:
            box = self.crop_boxes[self.key(i)]
            whole = min(box[2] - box[0], box[3] - box[1]) >= 100.0
            keypoints = np.clip(SPACECRAFT, box[:2], box[2:])
            results.append((keypoints, np.full(8, 0.95 if whole else 0.62), {}))
        return results


def make_run() -> ScaleSensitiveRun:
    samples = SimpleNamespace(triplets=[SimpleNamespace(sequence_index=0, target=0)])
    cfg = Config()
    cfg.data.input_size = (96, 96)  # crops of 48 px and up
    return ScaleSensitiveRun(model=None, cfg=cfg, codec=None, device=torch.device("cpu"), dataset=None,
                             samples=samples, crop_boxes={}, crops=None)


def test_an_unsure_crop_of_part_of_the_spacecraft_grows_to_all_of_it() -> None:
    run = make_run()
    run.crop_boxes[(0, 0)] = np.array([167.0, 117, 233, 183])  # 66 px around the centre
    inferred = dict(zip([0], run.infer([0])))
    assert inferred[0][1].mean() < DETECTION_CONFIDENCE
    run.rescale_unsure([0], inferred)
    box = run.crop_boxes[(0, 0)]
    assert box[2] - box[0] > 110.0  # 1.6 x 66 px, then the box of its keypoints with headroom
    assert inferred[0][1].mean() == 0.95
    assert np.ptp(inferred[0][0][:, 0]) > 100.0  # the keypoints spread over the spacecraft again


def test_a_confident_crop_or_a_rescale_that_does_not_help_is_kept() -> None:
    run = make_run()
    confident = np.array([130.0, 80, 270, 220])
    run.crop_boxes[(0, 0)] = confident.copy()
    inferred = dict(zip([0], run.infer([0])))
    run.rescale_unsure([0], inferred)
    np.testing.assert_array_equal(run.crop_boxes[(0, 0)], confident)
    tiny = np.array([180.0, 130, 220, 170])  # even 1.6x stays unsure: the first crop and result stay
    run.crop_boxes[(0, 0)] = tiny.copy()
    inferred = dict(zip([0], run.infer([0])))
    first = inferred[0]
    run.rescale_unsure([0], inferred)
    np.testing.assert_array_equal(run.crop_boxes[(0, 0)], tiny)
    assert inferred[0] is first
