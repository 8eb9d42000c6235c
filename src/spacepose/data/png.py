"""PNG files the fast way: the generator's encoder and a window decoder for training crops.

Both ends of the embedded default's image path are PNG, and both were bound by zlib on a CPU
(benchmarks/results/generator.md, loader.md). This module writes and reads ordinary PNG files
(any viewer or ``cv2.imread`` reads them) with two choices that make them cheap:

- **Encoding** (``encode_png``): every row uses filter type SUB (type NONE when stored, level 0),
  computed with NumPy, and the zlib stream is deflated by ISA-L (the ``isal`` package) at levels
  1-3, which on textured frames runs several times faster than zlib at a similar size; levels 4-9,
  and every level where ``isal`` is not installed, use the standard library's zlib. The output is
  a deterministic function of the pixels and the level.
- **Window decoding** (``decode_png_window``): a training crop needs the pixels of a small window
  of a large frame. PNG rows are deflated in one stream, so rows above the window must still be
  inflated, but rows below it need not be, and a SUB (or NONE) row is undone from its own bytes
  alone (the other filters depend on the row above): the window's rows are inflated up to its
  last row and un-filtered up to its last column. Files with other filters, bit depths, palettes
  or interlacing (PNGs written by other tools) are decoded in full with OpenCV instead
  (``read_image_window``).

Pixel arrays are OpenCV's: uint8 (H, W, 3) BGR, or (H, W) grey.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import cv2
import numpy as np

from spacepose.data.records import DataError

try:  # ISA-L's deflate: same streams as zlib, several times faster at levels 1-3
    from isal import isal_zlib
except ImportError:  # pragma: no cover - the package is a dependency on x86_64 and arm64
    isal_zlib = None

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_COLOUR_TYPE_CHANNELS = {0: 1, 2: 3}  # grey, RGB: the types this module writes and window-decodes
FILTER_NONE, FILTER_SUB = 0, 1


def _chunk(kind: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(payload, zlib.crc32(kind)))


def deflate(data, level: int) -> bytes:
    """A zlib stream of ``data`` (any contiguous buffer): ISA-L at levels 1-3 when installed, else zlib."""
    if 1 <= level <= 3 and isal_zlib is not None:
        # ISA-L's levels are 0..3; its 0 is a fast compressing level, not "stored", so our 1..3 map to 1..3.
        return isal_zlib.compress(data, level)
    return zlib.compress(data, level)


def encode_png(image: np.ndarray, level: int = 1, rgb: bool = False) -> bytes:
    """PNG bytes of uint8 ``image`` (H, W, 3) BGR (RGB with ``rgb``) or (H, W) grey, 8 bits per channel.

    ``level`` 0 stores the rows (filter NONE, no compression: fastest to read and write, largest);
    1-9 deflate SUB-filtered rows (1-3 through ISA-L when installed).
    """
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
        raise ValueError(f"encode_png: expected uint8 (H, W, 3) or (H, W), got {image.dtype} {image.shape}")
    if not 0 <= level <= 9:
        raise ValueError(f"encode_png: level must be in 0..9, got {level}")
    height, width = image.shape[:2]
    channels = 1 if image.ndim == 2 else 3
    if channels == 3 and not rgb:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)  # PNG stores RGB
    # Contiguous rows: NumPy's byte arithmetic is vectorised only on contiguous memory.
    pixels = np.ascontiguousarray(image).reshape(height, width * channels)
    rows = np.empty((height, 1 + width * channels), np.uint8)
    if level == 0:
        rows[:, 0] = FILTER_NONE
        rows[:, 1:] = pixels
    else:
        # SUB: each byte minus the same channel's byte one pixel to the left (mod 256).
        rows[:, 0] = FILTER_SUB
        rows[:, 1:1 + channels] = pixels[:, :channels]
        np.subtract(pixels[:, channels:], pixels[:, :-channels], out=rows[:, 1 + channels:])
    header = struct.pack(">IIBBBBB", width, height, 8, 0 if channels == 1 else 2, 0, 0, 0)
    return b"".join([
        PNG_SIGNATURE,
        _chunk(b"IHDR", header),
        _chunk(b"IDAT", deflate(rows, level)),
        _chunk(b"IEND", b""),
    ])


def png_header(data: bytes) -> tuple[int, int, int, int, int] | None:
    """(width, height, bit depth, colour type, interlace) from a PNG's IHDR, or None if not a PNG."""
    if len(data) < 33 or data[:8] != PNG_SIGNATURE or data[12:16] != b"IHDR":
        return None
    width, height, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", data[16:29])
    return width, height, depth, colour, interlace


def _idat_payload(data: bytes) -> bytes:
    """The concatenated IDAT chunks of a PNG (chunk CRCs are not checked)."""
    parts, offset = [], 8
    while offset + 8 <= len(data):
        (length,) = struct.unpack(">I", data[offset:offset + 4])
        kind = data[offset + 4:offset + 8]
        if kind == b"IDAT":
            parts.append(data[offset + 8:offset + 8 + length])
        elif kind == b"IEND":
            break
        offset += 12 + length
    return b"".join(parts)


def decode_png_window(data: bytes, rows: tuple[int, int], columns: tuple[int, int]) -> np.ndarray | None:
    """Pixels [y0:y1, x0:x1] of PNG ``data`` as uint8 (y1-y0, x1-x0, 3) BGR or (.., ..) grey.

    Returns None when the file is not one this fast path reads (not 8-bit grey/RGB, interlaced,
    or a window row filtered with UP, AVERAGE or PAETH); the caller then decodes in full. The
    window is clipped to the image. Rows below the window are never inflated, so damage there
    (a truncated file) goes unnoticed by this reader, and zlib's Adler-32, which covers the whole
    stream, is not verified; ``spacepose validate-data`` or a full decode checks files.
    """
    header = png_header(data)
    if header is None:
        return None
    width, height, depth, colour, interlace = header
    if depth != 8 or colour not in _COLOUR_TYPE_CHANNELS or interlace != 0:
        return None
    channels = _COLOUR_TYPE_CHANNELS[colour]
    y0, y1 = max(0, rows[0]), min(height, rows[1])
    x0, x1 = max(0, columns[0]), min(width, columns[1])
    if y1 <= y0 or x1 <= x0:
        return np.zeros((max(0, y1 - y0), max(0, x1 - x0)) + ((3,) if channels == 3 else ()), np.uint8)
    stride = 1 + width * channels
    inflater = (isal_zlib or zlib).decompressobj()
    try:
        raw = inflater.decompress(_idat_payload(data), y1 * stride)
    except (zlib.error, getattr(isal_zlib, "error", zlib.error)):
        return None
    if len(raw) < y1 * stride:
        return None
    window_rows = np.frombuffer(raw, np.uint8, count=(y1 - y0) * stride, offset=y0 * stride).reshape(y1 - y0, stride)
    filters = window_rows[:, 0]
    if np.any(filters > FILTER_SUB):
        return None
    # Un-filtering a SUB row is a running sum (mod 256) of each channel from the row's start.
    pixels = window_rows[:, 1:1 + x1 * channels].reshape(y1 - y0, x1, channels)
    sub = filters == FILTER_SUB
    if sub.all():
        pixels = np.cumsum(pixels, axis=1, dtype=np.uint8)
    elif sub.any():
        pixels = pixels.copy()
        pixels[sub] = np.cumsum(pixels[sub], axis=1, dtype=np.uint8)
    pixels = np.ascontiguousarray(pixels[:, x0:x1])
    if channels == 1:
        return pixels[..., 0]
    return cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR)  # vectorised; a reversed-stride copy is ~3x slower


def read_image_window(
    path: Path, rows: tuple[int, int], columns: tuple[int, int], try_window: bool = True
) -> tuple[np.ndarray, tuple[int, int], tuple[int, int], bool]:
    """The pixels of ``path`` in the window [y0:y1, x0:x1] (clipped to the image), BGR uint8.

    Returns (pixels, (x0, y0), (width, height), windowed): the window, the full-image position of
    its top-left pixel, the size of the whole image, and whether only the window was decoded.
    PNGs this module can window-decode are read partly (unless ``try_window`` is False); every
    other file is decoded in full with OpenCV and sliced (the result is the same). A PNG found
    not window-decodable costs its window's inflate on top: callers that read many files of one
    writer stop trying after the first (``TripletDataset``). Raises DataError naming the file
    when it cannot be read.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as error:
        reason = "does not exist" if not path.exists() else f"cannot be read ({error.strerror})"
        raise DataError(f"{path}: image {reason}") from None
    y0, x0 = max(0, rows[0]), max(0, columns[0])
    window = decode_png_window(data, rows, columns) if try_window else None
    if window is not None and window.ndim == 3:
        width, height = png_header(data)[:2]
        return window, (x0, y0), (width, height), True
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise DataError(f"{path}: image is not a readable image")
    pixels = np.ascontiguousarray(image[y0:max(y0, rows[1]), x0:max(x0, columns[1])])
    return pixels, (x0, y0), (image.shape[1], image.shape[0]), False
