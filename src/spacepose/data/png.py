"""PNG files the fast way: the generator's encoder and a window decoder for training crops.

Both ends of the embedded default's image path are PNG, and both were bound by zlib on a CPU
(benchmarks/results/generator.md, loader.md). This module writes and reads ordinary PNG files
(any viewer or ``cv2.imread`` reads them) laid out so that a crop's window can be read alone:

- **Bands of rows** (``encode_png``): rows come in bands of ``BAND_ROWS``; a band's first row is
  filtered SUB (each byte minus the byte one pixel to its left), the others UP (minus the byte
  above), so a band never refers to the band above it. Stored files (level 0) use NONE throughout.
- **Restart points**: the deflate stream is fully flushed (``Z_FULL_FLUSH``: byte-aligned, no
  back-references across it) at every band start, and the stream offsets of the band starts are
  kept in a private ancillary chunk ``spIX`` before the IDAT data (``>I`` rows per band, then one
  ``>I`` offset per band into the concatenated IDAT payload). Readers that do not know the chunk
  skip it; its 4th letter is upper-case ("unsafe to copy"), so PNG editors drop it when they
  rewrite the pixels.
- **Deflate** by ISA-L (the ``isal`` package) at levels 1-3, several times faster than zlib on
  textured frames at a similar size; levels 4-9, and every level where ``isal`` is not installed,
  use the standard library's zlib. The output is a deterministic function of pixels and level.
- **Window decoding** (``decode_png_window``): inflation starts at the restart point of the band
  holding the window's first row and stops after its last row; UP rows are undone over the
  window's columns only (a running sum down the rows), SUB rows from the row's start to the
  window's last column. Without an index (files of other writers, or of this module before it
  wrote one) inflation starts at the first row. Files with AVERAGE or PAETH rows, other bit depths,
  palettes or interlacing are decoded in full with OpenCV instead (``read_image_window``).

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
FILTER_NONE, FILTER_SUB, FILTER_UP = 0, 1, 2
INDEX_CHUNK = b"spIX"  # ancillary, private, unsafe to copy: the band restart points
BAND_ROWS = 16  # rows between restart points: ~0.3 % larger files than one unbroken stream


def _chunk(kind: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(payload, zlib.crc32(kind)))


def _compressor(level: int):
    """A zlib compressor: ISA-L at levels 1-3 when installed, else the standard library's."""
    if 1 <= level <= 3 and isal_zlib is not None:
        # ISA-L's levels are 0..3; its 0 is a fast compressing level, not "stored", so our 1..3 map to 1..3.
        return isal_zlib.compressobj(level)
    return zlib.compressobj(level)


def deflate_bands(rows: np.ndarray, band_rows: int, level: int) -> tuple[bytes, list[int]]:
    """A zlib stream of the filtered ``rows`` (H, 1 + W*C), fully flushed before every band of
    ``band_rows`` rows, and the stream offset at which each band's bytes start."""
    compressor = _compressor(level)
    flush_full = (isal_zlib or zlib).Z_FULL_FLUSH
    parts: list[bytes] = []
    offsets: list[int] = []
    written = 0
    for start in range(0, rows.shape[0], band_rows):
        if start:
            parts.append(compressor.flush(flush_full))
            written += len(parts[-1])
        # The zlib header comes with the first output; band 0 starts after its 2 bytes.
        chunk = compressor.compress(rows[start:start + band_rows])
        offsets.append(max(written, 2))
        parts.append(chunk)
        written += len(chunk)
    parts.append(compressor.flush())
    return b"".join(parts), offsets


def encode_png(image: np.ndarray, level: int = 1, rgb: bool = False) -> bytes:
    """PNG bytes of uint8 ``image`` (H, W, 3) BGR (RGB with ``rgb``) or (H, W) grey, 8 bits per channel.

    ``level`` 0 stores the rows (filter NONE, no compression: fastest to read and write, largest);
    1-9 deflate rows filtered SUB at band starts and UP elsewhere (1-3 through ISA-L when
    installed). The band restart points are indexed in the ``spIX`` chunk (module docstring).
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
        # UP: each byte minus the byte above (mod 256); SUB at band starts: minus the byte one pixel left.
        rows[:, 0] = FILTER_UP
        rows[0, 1:] = pixels[0]
        np.subtract(pixels[1:], pixels[:-1], out=rows[1:, 1:])
        starts = np.arange(0, height, BAND_ROWS)
        rows[starts, 0] = FILTER_SUB
        rows[starts, 1:1 + channels] = pixels[starts, :channels]
        rows[starts, 1 + channels:] = pixels[starts, channels:] - pixels[starts, :-channels]  # uint8 wraps
    stream, offsets = deflate_bands(rows, BAND_ROWS, level)
    header = struct.pack(">IIBBBBB", width, height, 8, 0 if channels == 1 else 2, 0, 0, 0)
    index = struct.pack(f">I{len(offsets)}I", BAND_ROWS, *offsets)
    return b"".join([
        PNG_SIGNATURE,
        _chunk(b"IHDR", header),
        _chunk(INDEX_CHUNK, index),
        _chunk(b"IDAT", stream),
        _chunk(b"IEND", b""),
    ])


def png_header(data: bytes) -> tuple[int, int, int, int, int] | None:
    """(width, height, bit depth, colour type, interlace) from a PNG's IHDR, or None if not a PNG."""
    if len(data) < 33 or data[:8] != PNG_SIGNATURE or data[12:16] != b"IHDR":
        return None
    width, height, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", data[16:29])
    return width, height, depth, colour, interlace


def _png_data(data: bytes) -> tuple[bytes, bytes | None]:
    """The concatenated IDAT payload of a PNG and its ``spIX`` payload (None if absent); chunk CRCs
    are not checked."""
    parts, index, offset = [], None, 8
    while offset + 8 <= len(data):
        (length,) = struct.unpack(">I", data[offset:offset + 4])
        kind = data[offset + 4:offset + 8]
        if kind == b"IDAT":
            parts.append(data[offset + 8:offset + 8 + length])
        elif kind == INDEX_CHUNK:
            index = data[offset + 8:offset + 8 + length]
        elif kind == b"IEND":
            break
        offset += 12 + length
    return b"".join(parts), index


def _restart_point(index: bytes | None, height: int, payload_size: int, row: int) -> tuple[int, int] | None:
    """(first row, payload offset) of the indexed band holding ``row``; None without a valid index."""
    if index is None or len(index) < 8 or len(index) % 4:
        return None
    band_rows, *offsets = struct.unpack(f">{len(index) // 4}I", index)
    if band_rows < 1 or len(offsets) != -(-height // band_rows):
        return None
    if any(b <= a for a, b in zip(offsets, offsets[1:])) or not 2 <= offsets[0] or offsets[-1] >= payload_size:
        return None
    band = row // band_rows
    return band * band_rows, offsets[band]


def _unfilter(filtered: np.ndarray, prior_row_missing: bool, columns: tuple[int, int], channels: int) -> np.ndarray | None:
    """Raw bytes of PNG rows (R, 1 + W*C) over pixel ``columns`` [x0, x1): (R, x1-x0, C) uint8.

    Rows may be NONE, SUB or UP (None for AVERAGE or PAETH). An UP row adds the raw row above, so
    the rows are undone as a running sum down each column, restarted at every NONE or SUB row;
    the first row must not be UP when ``prior_row_missing`` (the row above it was not inflated;
    above the image's first row, PNG's prior row is zeros).
    """
    x0, x1 = columns
    filters = filtered[:, 0]
    if np.any(filters > FILTER_UP):
        return None
    up = filters == FILTER_UP
    if up[0] and prior_row_missing:
        return None
    values = filtered[:, 1 + x0 * channels:1 + x1 * channels].reshape(len(filtered), x1 - x0, channels).copy()
    sub = filters == FILTER_SUB
    if sub.any():  # a SUB row is a running sum along the row, from its first pixel
        values[sub] = np.cumsum(filtered[sub, 1:1 + x1 * channels].reshape(-1, x1, channels), axis=1, dtype=np.uint8)[:, x0:]
    if up.any():
        _undo_up(values, up)
    return values


def _undo_up(values: np.ndarray, up: np.ndarray) -> None:
    """In place, for rows (R, ...) of uint8: raw[i] = values[i] + raw[i - 1] where ``up[i]`` (mod 256).

    Rows between restarts (the rows that are not UP, and row 0) are undone in order; when the
    restarts are evenly spaced (the bands of this module's files) all bands advance together, one
    vectorised add per row position of a band instead of one per row.
    """
    rows = len(values)
    restarts = np.flatnonzero(~up[1:]) + 1
    restarts = np.concatenate([[0], restarts])
    period = int(restarts[1] - restarts[0]) if len(restarts) > 1 else rows
    if np.array_equal(restarts, np.arange(0, rows, period)):
        full = rows // period * period
        blocks = values[:full].reshape(full // period, period, -1)
        for j in range(1, period):
            np.add(blocks[:, j], blocks[:, j - 1], out=blocks[:, j])
        tail = values[full:]
        for j in range(1, len(tail)):
            np.add(tail[j], tail[j - 1], out=tail[j])
        return
    for i in np.flatnonzero(up):
        if i:
            np.add(values[i], values[i - 1], out=values[i])


def decode_png_window(data: bytes, rows: tuple[int, int], columns: tuple[int, int]) -> np.ndarray | None:
    """Pixels [y0:y1, x0:x1] of PNG ``data`` as uint8 (y1-y0, x1-x0, 3) BGR or (.., ..) grey.

    Returns None when the file is not one this fast path reads (not 8-bit grey/RGB, interlaced,
    or a needed row filtered with AVERAGE or PAETH); the caller then decodes in full. The window is
    clipped to the image. With the ``spIX`` index, inflation starts at the window's band; without
    it, at the first row. Rows outside the inflated span are never read, so damage there (a
    truncated file) goes unnoticed by this reader, and zlib's Adler-32, which covers the whole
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
    payload, index = _png_data(data)
    restart = _restart_point(index, height, len(payload), y0)
    library = isal_zlib or zlib
    if restart is None:  # from the stream's start (zlib header)
        first, inflater, stream = 0, library.decompressobj(), payload
    else:  # a raw deflate stream from the band's restart point
        first, offset = restart
        inflater, stream = library.decompressobj(-15), memoryview(payload)[offset:]
    try:
        raw = inflater.decompress(stream, (y1 - first) * stride)
    except (zlib.error, getattr(isal_zlib, "error", zlib.error)):
        return None
    if len(raw) < (y1 - first) * stride:
        return None
    filtered = np.frombuffer(raw, np.uint8, count=(y1 - first) * stride).reshape(y1 - first, stride)
    # Un-filter from the last restart row (NONE or SUB) at or above y0: rows above it are not needed.
    restarts = np.flatnonzero(filtered[:y0 - first + 1, 0] != FILTER_UP)
    start = int(restarts[-1]) if len(restarts) else 0
    pixels = _unfilter(filtered[start:], first + start > 0, (x0, x1), channels)
    if pixels is None:
        return None
    pixels = np.ascontiguousarray(pixels[y0 - first - start:])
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
