"""JPEG round trips, the one implementation: the generator's and the restyled camera looks', the
training augmentation's and the colour benchmark's."""

from __future__ import annotations

import cv2
import numpy as np


def jpeg_round_trip(image: np.ndarray, quality: int, subsample: bool = True) -> np.ndarray:
    """uint8 (H, W, 3) BGR -> the same image encoded and decoded by OpenCV's JPEG codec at
    ``quality`` (1-100), with its default 4:2:0 chroma subsampling or, ``subsample=False``, 4:4:4."""
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
    if not subsample:
        params += [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444]
    ok, data = cv2.imencode(".jpg", image, params)
    if not ok:
        raise RuntimeError("OpenCV could not encode a JPEG")
    return cv2.imdecode(data, cv2.IMREAD_COLOR)
