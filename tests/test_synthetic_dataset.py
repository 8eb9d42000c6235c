"""Generated datasets: labels against the renders, ground-truth flow, format, determinism, CLI."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from spacepose import geometry
from spacepose.cli import generate as cli
from spacepose.data import load_dataset
from spacepose.data.records import DataError, extras_path
from spacepose.data.validate import validate_dataset
from spacepose.synthetic import labels, writer
from spacepose.synthetic.writer import GeneratorOptions, generate_dataset


@pytest.fixture(scope="module")
def generated(tmp_path_factory) -> Path:
    options = GeneratorOptions(
        sequences=3,
        frames=10,
        width=256,
        height=192,
        seed=3,
        extras=("depth", "mask", "flow"),
        gap=3,
        workers=1,
        preview=True,
    )
    return generate_dataset(tmp_path_factory.mktemp("synthetic") / "data", options, progress=False)


def _frames(dataset):
    return [f for split in dataset.splits.values() for s in split for f in s.frames]


def _read_mask(dataset, frame) -> np.ndarray:
    return cv2.imread(str(extras_path(dataset.extras_root, frame, "mask")), cv2.IMREAD_UNCHANGED)


def _read_depth(dataset, frame) -> np.ndarray:
    with np.load(extras_path(dataset.extras_root, frame, "depth")) as data:
        return data["depth"]


def test_dataset_loads_and_validates(generated):
    dataset = load_dataset(generated)
    report = validate_dataset(dataset, decode_all=True)
    assert report.ok, report.problems
    assert dataset.source == "synthetic" and dataset.num_keypoints == 8
    assert {k: [s.name for s in v] for k, v in dataset.splits.items()} == {
        "train": ["RT000"],
        "val": ["RT001"],
        "test": ["RT002"],
    }
    assert not np.any(dataset.camera.dist)
    frame = dataset.splits["val"][0].frames[4]
    assert frame.image_path.name == "img004_RT001.png" and frame.timestamp == pytest.approx(0.4)
    assert cv2.imread(str(frame.image_path)).shape == (192, 256, 3)


def test_keypoints_are_the_exact_projection(generated):
    dataset = load_dataset(generated)
    for frame in _frames(dataset):
        expected = geometry.project_points(frame.q, frame.t, dataset.keypoints_3d, dataset.camera.K)
        np.testing.assert_allclose(frame.keypoints_2d, expected, atol=1e-3)


def test_visibility_agrees_with_mask_and_depth(generated):
    dataset = load_dataset(generated)
    visible_count = occluded_count = 0
    for frame in _frames(dataset):
        mask, depth = _read_mask(dataset, frame) > 0, _read_depth(dataset, frame)
        z = geometry.transform_points(frame.q, frame.t, dataset.keypoints_3d)[:, 2]
        for (u, v), zk, visible in zip(frame.keypoints_2d, z, frame.visibility):
            col, row = int(np.floor(u + 0.5)), int(np.floor(v + 0.5))
            if not (0 <= col < 256 and 0 <= row < 192):
                assert not visible
                continue
            window = (slice(max(row - 2, 0), row + 3), slice(max(col - 2, 0), col + 3))
            if visible:
                visible_count += 1
                assert mask[window].any()  # on the rendered spacecraft (corners may sit on its edge)
            else:
                occluded_count += 1
                assert 0 < depth[row, col] < zk - labels.depth_tolerance(zk)  # something in front
    assert visible_count > 100 and occluded_count > 5


def test_mesh_visibility_without_a_rendering_gives_the_rendered_labels(generated):
    from spacepose.synthetic.spacecraft import proba2_model

    dataset = load_dataset(generated)
    triangles = proba2_model().mesh.triangles()
    cam = dataset.camera
    computed = np.array([labels.mesh_visibility(f.q, f.t, dataset.keypoints_3d, triangles, cam.K, cam.dist,
                                                (cam.width, cam.height)) for f in _frames(dataset)])
    rendered = np.array([f.visibility for f in _frames(dataset)])
    np.testing.assert_array_equal(computed, rendered)
    assert rendered.sum() > 100 and (~rendered).sum() > 5


def test_bbox_encloses_the_mask(generated):
    dataset = load_dataset(generated)
    for frame in _frames(dataset):
        rows, cols = np.nonzero(_read_mask(dataset, frame))
        x0, y0, x1, y1 = frame.bbox
        assert x0 <= cols.min() - 0.5 and x1 >= cols.max() + 0.5
        assert y0 <= rows.min() - 0.5 and y1 >= rows.max() + 0.5
        assert x1 - x0 == pytest.approx(cols.max() - cols.min() + 1)  # tight


def test_depth_and_mask_extras_agree(generated):
    dataset = load_dataset(generated)
    frame = _frames(dataset)[5]
    depth, mask = _read_depth(dataset, frame), _read_mask(dataset, frame)
    assert depth.dtype == np.float32 and mask.dtype == np.uint8
    np.testing.assert_array_equal(depth > 0, mask > 0)
    # Every surface point is within the model's bounding radius (1.15 m) of the body origin.
    assert np.all(np.abs(depth[mask > 0] - frame.t[2]) < 1.15)


def _warp_error(image_t, image_n, flow, valid) -> float:
    height, width = valid.shape
    u, v = np.meshgrid(np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32))
    warped = cv2.remap(image_n, u + flow[..., 0], v + flow[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return float(np.abs(warped.astype(float) - image_t.astype(float))[valid].mean())


def test_ground_truth_flow_warps_the_neighbour_onto_the_frame(generated):
    dataset = load_dataset(generated)
    gap = 3
    best = None
    for split in dataset.splits.values():
        frames = split[0].frames
        frame = frames[4]
        path = extras_path(dataset.extras_root, frame, "flow", gap, "next")
        with np.load(path) as data:
            flow, valid = data["flow"], data["valid"]
        assert flow.shape == (192, 256, 2) and flow.dtype == np.float32 and valid.dtype == bool
        motion = np.linalg.norm(flow[valid], axis=1).mean() if valid.any() else 0.0
        if valid.sum() > 300 and (best is None or motion > best[0]):
            best = (motion, frame, frames[4 + gap], flow, valid)
    motion, frame, neighbour, flow, valid = best
    assert motion > 0.5
    image_t = cv2.imread(str(frame.image_path), cv2.IMREAD_GRAYSCALE)
    image_n = cv2.imread(str(neighbour.image_path), cv2.IMREAD_GRAYSCALE)
    # Keep pixels whose 3 x 3 neighbourhood is valid, so bilinear sampling stays on the spacecraft.
    inner = cv2.erode(valid.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    true_error = _warp_error(image_t, image_n, flow, inner)
    wrong = {
        "negated": _warp_error(image_t, image_n, -flow, inner),
        "half pixel in u": _warp_error(image_t, image_n, flow + np.float32([0.5, 0.0]), inner),
        "half pixel in v": _warp_error(image_t, image_n, flow + np.float32([0.0, 0.5]), inner),
    }
    assert true_error < 3.0
    for name, error in wrong.items():
        assert true_error < 0.8 * error, name


def test_edge_frames_have_clamped_flow_named_by_distance(generated):
    dataset = load_dataset(generated)
    frames = dataset.splits["train"][0].frames
    root = dataset.extras_root
    flow_dir = extras_path(root, frames[0], "flow", 1, "prev").parent
    assert not list(flow_dir.glob("img000_RT000_g*_prev.npz"))  # frame 0 has no earlier neighbour
    assert extras_path(root, frames[1], "flow", 1, "prev").is_file()  # 1 -> 0
    assert extras_path(root, frames[5], "flow", 3, "prev").is_file()
    assert extras_path(root, frames[8], "flow", 1, "next").is_file()  # 8 -> 9
    assert not extras_path(root, frames[8], "flow", 3, "next").exists()


def test_dataset_json_describes_the_sequences(generated):
    info = json.loads((generated / "dataset.json").read_text())
    assert info["format"] == "spacepose-seq/1" and info["image_size"] == [256, 192]
    assert info["generator"]["options"]["seed"] == 3 and "workers" not in info["generator"]["options"]
    bins = info["generator"]["distance_bins_m"]
    assert set(info["sequences"]) == {"RT000", "RT001", "RT002"}
    for entry in info["sequences"].values():
        lo, hi = bins[entry["distance_bin"]]
        assert lo <= entry["range_m"]["min"] <= entry["range_m"]["max"] <= hi
        assert entry["trajectory"] in ("spline", "helix")
        assert entry["background"] in ("earth", "space") and entry["lighting"] in ("easy", "hard")
    sheet = cv2.imread(str(generated / "preview.png"))
    assert sheet is not None and sheet.shape[0] > 3 * 100


def _tiny(seed: int = 7, **changes) -> GeneratorOptions:
    return GeneratorOptions(**{"sequences": 2, "frames": 3, "width": 64, "height": 48, "seed": seed, "workers": 1, **changes})


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_whatever_the_workers(tmp_path):
    extras = {"extras": ("depth", "mask", "flow"), "gap": 1}
    one = _files(generate_dataset(tmp_path / "one", _tiny(**extras), progress=False))
    two = _files(generate_dataset(tmp_path / "two", _tiny(**extras, workers=2), progress=False))
    assert one.keys() == two.keys()
    assert {"images/RT001/img002_RT001.png", "extras/RT001/flow/img001_RT001_g1_next.npz"} <= one.keys()
    assert one == two  # images, tables, JSON and the .npz extras, byte for byte
    other = _files(generate_dataset(tmp_path / "other", _tiny(seed=8, extras=("mask",)), progress=False))
    assert other["train.csv"] != one["train.csv"]
    assert other["images/RT000/img000_RT000.png"] != one["images/RT000/img000_RT000.png"]


def test_refuses_a_non_empty_folder_unless_overwrite(tmp_path):
    out = tmp_path / "data"
    generate_dataset(out, _tiny(sequences=3, splits=(1.0, 1.0, 1.0)), progress=False)
    (out / "notes.txt").write_text("mine")
    with pytest.raises(DataError, match="not empty"):
        generate_dataset(out, _tiny(), progress=False)
    generate_dataset(out, _tiny(sequences=1, splits=(1.0, 0.0, 0.0), overwrite=True), progress=False)
    assert (out / "notes.txt").read_text() == "mine"  # only generated files are replaced
    assert not (out / "images" / "RT002").exists() and not (out / "test.csv").exists()
    assert [s.name for s in load_dataset(out).splits["train"]] == ["RT000"]


def test_an_interrupted_run_does_not_look_complete(tmp_path, monkeypatch):
    original = writer.SequenceWriter.write_sequence

    def failing(self, job, progress=None):
        if job.index == 1:
            raise KeyboardInterrupt
        return original(self, job, progress)

    monkeypatch.setattr(writer.SequenceWriter, "write_sequence", failing)
    out = tmp_path / "data"
    with pytest.raises(KeyboardInterrupt):
        generate_dataset(out, _tiny(), progress=False)
    assert (out / "images" / "RT000" / "img000_RT000.png").is_file()
    assert not (out / "dataset.json").exists()
    with pytest.raises(DataError):
        load_dataset(out, format="neutral")


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    return parser.parse_args(argv)


def test_cli_writes_a_dataset(tmp_path, capsys):
    out = tmp_path / "cli"
    args = _parse(
        ["--out", str(out), "--sequences", "2", "--frames", "2", "--size", "48x32", "--seed", "1", "--shares", "50/50/0",
         "--background", "space", "--lighting", "hard", "--extras", "depth", "--workers", "1", "--no-progress",
         "--rotation-rate", "2,9"]
    )
    assert cli.options_from_args(args).rotation_rate_deg_s == (2.0, 9.0)
    assert cli.run(args) == 0
    info = json.loads((out / "dataset.json").read_text())
    assert info["image_size"] == [48, 32] and info["extras"]["kinds"] == ["depth"]
    assert all(s["background"] == "space" and s["lighting"] == "hard" for s in info["sequences"].values())
    assert sorted(p.name for p in (out / "splits").iterdir()) == ["train.txt", "val.txt"]
    assert "wrote 2 sequences" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [["--size", "48by32"], ["--shares", "70/30"], ["--extras", "depth,normals"],
                                  ["--rotation-rate", "9,2"], ["--rotation-rate", "fast"]])
def test_cli_rejects_malformed_values(tmp_path, argv):
    with pytest.raises(SystemExit):
        _parse(["--out", str(tmp_path)] + argv)


def test_cli_reports_missing_egl(tmp_path, monkeypatch, capsys):
    import moderngl

    def broken(**kwargs):
        raise Exception("libEGL.so.1: cannot open shared object file")

    monkeypatch.setattr(moderngl, "create_standalone_context", broken)
    args = _parse(["--out", str(tmp_path / "x"), "--sequences", "1", "--frames", "1", "--size", "32x32", "--workers", "1", "--no-progress"])
    assert cli.run(args) == 2
    assert "apt-get install libegl1 libgl1-mesa-dri" in capsys.readouterr().err


def test_png_levels_are_lossless_and_level_zero_stores():
    rng = np.random.default_rng(0)
    image = cv2.GaussianBlur(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8), (0, 0), 1.5)
    stored = writer.encode_png(image, 0)  # the writer's encoder (spacepose.data.png; tests/test_png.py)
    packed = writer.encode_png(image, 1)
    for data in (stored, packed):
        assert np.array_equal(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR), image)
    assert len(stored) >= image.size and len(packed) < len(stored)
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    args = parser.parse_args(["--out", "x", "--png-compression", "0"])
    assert cli.options_from_args(args).png_compression == 0


def _children(pid: int) -> set[int]:
    found = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        found |= {int(c) for c in (task / "children").read_text().split()}
    return found


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="reads the process tree from /proc")
def test_a_killed_generate_leaves_no_worker_rendering(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    command = [sys.executable, "-m", "spacepose", "generate", "--out", str(tmp_path / "data"), "--sequences", "400",
               "--frames", "4", "--size", "64x48", "--workers", "2", "--no-progress"]
    parent = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not list((tmp_path / "data" / "images").glob("*/*.png")) and time.monotonic() < deadline:
        time.sleep(0.2)
    workers = _children(parent.pid)
    assert workers, "the generator started no worker"
    parent.send_signal(signal.SIGKILL)  # no clean-up at all
    parent.wait()
    deadline = time.monotonic() + 60
    while any(Path(f"/proc/{w}").exists() for w in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    alive = [w for w in workers if Path(f"/proc/{w}").exists()
             and "Z" not in (Path(f"/proc/{w}/stat").read_text().split()[2:3] or ["Z"])]
    assert not alive, f"workers {alive} outlived their parent"
    assert len(list((tmp_path / "data" / "images").iterdir())) < 400
