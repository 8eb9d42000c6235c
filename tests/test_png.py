"""The generator's PNG encoder and the window decoder of training crops (spacepose.data.png)."""

import struct
import zlib

import cv2
import numpy as np
import pytest

from spacepose.data import png
from spacepose.data.crop import crop_affine, crop_footprint, offset_affine, warp_to_crop
from spacepose.data.png import decode_png_window, encode_png, read_image_window
from spacepose.data.records import DataError


def textured(height=45, width=70, seed=0):
    """A BGR frame with smooth shading and noise: every filter and deflate path gets exercised."""
    rng = np.random.default_rng(seed)
    ramp = np.linspace(0, 200, width)[None, :, None] + np.linspace(0, 50, height)[:, None, None]
    return np.clip(ramp + rng.normal(0, 20, (height, width, 3)), 0, 255).astype(np.uint8)


def decode(data: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)


@pytest.mark.parametrize("level", [0, 1, 2, 3, 6, 9])
def test_encode_round_trips_through_opencv(level):
    image = textured()
    assert np.array_equal(decode(encode_png(image, level)), image)
    grey = image[..., 1].copy()
    assert np.array_equal(decode(encode_png(grey, level)), grey)


def test_encode_is_deterministic_and_compresses():
    image = textured()
    assert encode_png(image, 1) == encode_png(image.copy(), 1)
    stored = encode_png(image, 0)
    assert len(stored) > image.size  # every byte kept, plus a filter byte a row
    assert len(encode_png(image, 1)) < 0.95 * len(stored)  # noisy: little to gain
    space = np.zeros_like(image)
    space[10:20, 30:50] = image[10:20, 30:50]
    assert len(encode_png(space, 1)) < 0.15 * len(encode_png(space, 0))


def test_encode_without_isal_uses_zlib(monkeypatch):
    image = textured()
    monkeypatch.setattr(png, "isal_zlib", None)
    assert np.array_equal(decode(encode_png(image, 1)), image)


def test_encode_refuses_other_arrays():
    with pytest.raises(ValueError, match="uint8"):
        encode_png(np.zeros((4, 4, 3), np.float32))
    with pytest.raises(ValueError, match="uint8"):
        encode_png(np.zeros((4, 4, 4), np.uint8))
    with pytest.raises(ValueError, match="level"):
        encode_png(np.zeros((4, 4, 3), np.uint8), 10)


@pytest.mark.parametrize("level", [0, 1, 6])
@pytest.mark.parametrize(
    "rows, columns",
    [((5, 20), (7, 40)), ((0, 45), (0, 70)), ((-3, 9), (60, 95)), ((40, 60), (-5, 3)), ((16, 17), (3, 4)), ((15, 33), (0, 70))],
)
def test_window_equals_the_slice(level, rows, columns):
    image = textured()
    window = decode_png_window(encode_png(image, level), rows, columns)
    expected = image[max(0, rows[0]):rows[1], max(0, columns[0]):columns[1]]
    assert window.dtype == np.uint8 and np.array_equal(window, expected)


def test_grey_window():
    grey = textured()[..., 2].copy()
    assert np.array_equal(decode_png_window(encode_png(grey, 1), (3, 30), (2, 50)), grey[3:30, 2:50])


def _chunk(kind: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))


def foreign_png(image: np.ndarray, filter_type: int) -> bytes:
    """A PNG as another writer might make it: one zlib stream, no index, rows filtered UP (2) or
    PAETH (4) (the first row NONE)."""
    rgb = image[..., ::-1].reshape(image.shape[0], -1).astype(np.int16)
    above = np.concatenate([np.zeros_like(rgb[:1]), rgb[:-1]])
    if filter_type == 2:
        filtered = rgb - above
    else:
        left = np.concatenate([np.zeros_like(rgb[:, :3]), rgb[:, :-3]], axis=1)
        upper_left = np.concatenate([np.zeros_like(above[:, :3]), above[:, :-3]], axis=1)
        estimate = left + above - upper_left
        pa, pb, pc = np.abs(estimate - left), np.abs(estimate - above), np.abs(estimate - upper_left)
        predictor = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, above, upper_left))
        filtered = rgb - predictor
    rows = np.concatenate([np.full((image.shape[0], 1), filter_type), filtered], axis=1).astype(np.uint8)
    rows[0, 0], rows[0, 1:] = 0, rgb[0]
    header = struct.pack(">IIBBBBB", image.shape[1], image.shape[0], 8, 2, 0, 0, 0)
    return png.PNG_SIGNATURE + _chunk(b"IHDR", header) + _chunk(b"IDAT", zlib.compress(rows.tobytes())) + _chunk(b"IEND", b"")


def chunks(data: bytes) -> dict[bytes, bytes]:
    found, offset = {}, 8
    while offset < len(data):
        (length,) = struct.unpack(">I", data[offset:offset + 4])
        found[data[offset + 4:offset + 8]] = data[offset + 8:offset + 8 + length]
        offset += 12 + length
    return found


def rebuilt(data: bytes, index: bytes | None) -> bytes:
    """``data`` with its spIX chunk replaced by ``index`` (dropped when None)."""
    parts = chunks(data)
    spix = _chunk(png.INDEX_CHUNK, index) if index is not None else b""
    return png.PNG_SIGNATURE + _chunk(b"IHDR", parts[b"IHDR"]) + spix + _chunk(b"IDAT", parts[b"IDAT"]) + _chunk(b"IEND", b"")


def test_up_rows_without_an_index_decode_from_the_first_row():
    image = textured()
    data = foreign_png(image, 2)
    assert np.array_equal(decode(data), image)  # a valid PNG
    assert np.array_equal(decode_png_window(data, (20, 40), (7, 40)), image[20:40, 7:40])
    assert np.array_equal(decode_png_window(rebuilt(encode_png(image, 1), None), (33, 45), (0, 9)), image[33:45, 0:9])


def test_mixed_row_filters_without_an_index():
    # Rows of NONE, SUB and UP in no regular pattern (another writer's choices): undone row by row.
    image = textured(60, 50, seed=4)
    rgb = image[..., ::-1].reshape(60, -1).astype(np.int16)
    kinds = np.random.default_rng(1).choice([0, 1, 2], 60)
    kinds[0] = 1
    left = np.concatenate([np.zeros_like(rgb[:, :3]), rgb[:, :-3]], axis=1)
    above = np.concatenate([np.zeros_like(rgb[:1]), rgb[:-1]])
    filtered = np.where(kinds[:, None] == 0, rgb, np.where(kinds[:, None] == 1, rgb - left, rgb - above))
    rows = np.concatenate([kinds[:, None], filtered], axis=1).astype(np.uint8)
    header = struct.pack(">IIBBBBB", 50, 60, 8, 2, 0, 0, 0)
    data = png.PNG_SIGNATURE + _chunk(b"IHDR", header) + _chunk(b"IDAT", zlib.compress(rows.tobytes())) + _chunk(b"IEND", b"")
    assert np.array_equal(decode(data), image)
    for window in [((0, 60), (0, 50)), ((13, 41), (9, 30)), ((59, 60), (49, 50))]:
        assert np.array_equal(decode_png_window(data, *window), image[window[0][0]:window[0][1], window[1][0]:window[1][1]])


def test_band_index_restarts_inflation_at_the_window():
    image = textured(100, 70, seed=2)
    data = encode_png(image, 1)
    index = struct.unpack(">8I", chunks(data)[png.INDEX_CHUNK])
    assert index[0] == png.BAND_ROWS == 16 and len(index) == 1 + 7  # ceil(100 / 16) bands
    payload = chunks(data)[b"IDAT"]
    # Scramble the first two bands' deflate bytes: a window below them never inflates them.
    broken = bytearray(payload)
    broken[index[1] + 1:index[3] - 1] = bytes(index[3] - index[1] - 2)
    start = data.index(payload)
    damaged = data[:start] + bytes(broken) + data[start + len(payload):]
    assert np.array_equal(decode_png_window(damaged, (40, 75), (5, 66)), image[40:75, 5:66])
    window = decode_png_window(damaged, (3, 20), (5, 66))
    assert window is None or not np.array_equal(window, image[3:20, 5:66])


def test_invalid_index_is_ignored():
    image = textured(100, 70, seed=2)
    data = encode_png(image, 1)
    index = chunks(data)[png.INDEX_CHUNK]
    bad = struct.pack(">8I", 16, 9, 5, 7, 8, 9, 10, 11)  # offsets must increase
    assert len(bad) == len(index)
    tampered = rebuilt(data, bad)
    assert np.array_equal(decode(tampered), image)
    assert np.array_equal(decode_png_window(tampered, (50, 90), (0, 70)), image[50:90])


def test_other_filters_fall_back_to_opencv(tmp_path):
    image = textured()
    data = foreign_png(image, 4)
    assert np.array_equal(decode(data), image)  # a valid PNG
    assert decode_png_window(data, (5, 20), (7, 40)) is None
    path = tmp_path / "paeth.png"
    path.write_bytes(data)
    window, offset, size, windowed = read_image_window(path, (5, 20), (7, 40))
    assert np.array_equal(window, image[5:20, 7:40]) and offset == (7, 5) and size == (70, 45) and not windowed


def test_read_window_of_other_formats(tmp_path):
    image = textured()
    for name, params in [("a.png", [cv2.IMWRITE_PNG_COMPRESSION, 9]), ("b.bmp", [])]:
        cv2.imwrite(str(tmp_path / name), image, params)
        window, offset, size, _ = read_image_window(tmp_path / name, (-2, 30), (10, 100))
        assert np.array_equal(window, image[0:30, 10:70]) and offset == (10, 0) and size == (70, 45)
    ours = tmp_path / "ours.png"
    ours.write_bytes(encode_png(image, 1))
    for try_window in (True, False):
        window, offset, size, windowed = read_image_window(ours, (3, 30), (10, 40), try_window)
        assert np.array_equal(window, image[3:30, 10:40]) and windowed == try_window


def test_read_window_errors_name_the_file(tmp_path):
    with pytest.raises(DataError, match="missing.png.*does not exist"):
        read_image_window(tmp_path / "missing.png", (0, 4), (0, 4))
    broken = tmp_path / "broken.png"
    broken.write_bytes(encode_png(textured(), 1)[:40])
    with pytest.raises(DataError, match="broken.png.*not a readable image"):
        read_image_window(broken, (0, 40), (0, 40))


def test_window_warp_equals_full_warp():
    """Warping the window with the offset affine gives the crop of the full image."""
    image = textured(120, 160, seed=3)
    data = encode_png(image, 1)
    for rotation, size in [(0.0, (32, 32)), (35.0, (24, 40)), (170.0, (48, 48))]:
        affine = crop_affine(np.array([60.0, 40.0, 100.0, 75.0]), size, 1.2, 1.1, (0.05, -0.03), rotation)
        rows, columns = crop_footprint([affine], size)
        window = decode_png_window(data, rows, columns)
        offset = (max(0, columns[0]), max(0, rows[0]))
        direct = warp_to_crop(image, affine, size).astype(int)
        windowed = warp_to_crop(window, offset_affine(affine, offset), size).astype(int)
        assert np.abs(direct - windowed).max() <= 1 and np.mean(direct != windowed) < 0.01
        assert window.shape[0] * window.shape[1] < image.shape[0] * image.shape[1]
