"""A contact sheet of a generated dataset: a row per sequence, a few frames per row, labels drawn.

Keypoints are drawn green when visible and red when occluded or outside the image, the bounding box
yellow; each row is captioned with the sequence name, trajectory, distance bin, background and
lighting.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from spacepose.data.records import Frame

MAX_ROWS = 12


def _thumbnail(frame: Frame, width: int) -> np.ndarray:
    image = cv2.imread(str(frame.image_path), cv2.IMREAD_COLOR)
    if image is None:
        raise FileNotFoundError(f"{frame.image_path}: cannot read the image for the preview")
    scale = width / image.shape[1]
    thumb = cv2.resize(image, (width, max(1, round(image.shape[0] * scale))), interpolation=cv2.INTER_AREA)
    if frame.bbox is not None:
        x0, y0, x1, y1 = (np.asarray(frame.bbox) + 0.5) * scale - 0.5
        cv2.rectangle(thumb, (int(round(x0)), int(round(y0))), (int(round(x1)), int(round(y1))), (0, 220, 255), 1)
    for (u, v), visible in zip(frame.keypoints_2d, frame.visibility):
        centre = (int(round((u + 0.5) * scale - 0.5)), int(round((v + 0.5) * scale - 0.5)))
        cv2.circle(thumb, centre, 3, (0, 255, 0) if visible else (0, 0, 255), -1 if visible else 1)
    return thumb


def write_contact_sheet(path: Path, results: list, columns: int = 4, thumb_width: int = 320) -> None:
    """Write the sheet for ``results`` (writer.SequenceResult; the first MAX_ROWS sequences)."""
    rows = []
    for result in results[:MAX_ROWS]:
        frames = result.frames
        picks = np.unique(np.linspace(0, len(frames) - 1, columns).round().astype(int))
        thumbs = [_thumbnail(frames[i], thumb_width) for i in picks]
        thumbs += [np.zeros_like(thumbs[0])] * (columns - len(thumbs))
        row = np.concatenate(thumbs, axis=1)
        info = result.info
        caption = (
            f"{result.name}  {info.get('trajectory')}  {info.get('distance_bin')}  "
            f"{info.get('background')}  {info.get('lighting')}"
        )
        banner = np.zeros((22, row.shape[1], 3), dtype=np.uint8)
        cv2.putText(banner, caption, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        rows.append(np.concatenate([banner, row], axis=0))
    sheet = np.concatenate(rows, axis=0)
    ok, data = cv2.imencode(".png", sheet)
    if not ok:
        raise RuntimeError("OpenCV could not encode the contact sheet")
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data.tobytes())
    os.replace(tmp, path)
