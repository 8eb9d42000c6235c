"""Triplet sampling, crop affines, augmentation and the TripletDataset, on fixtures built here."""

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader, default_collate

from spacepose.config import Config, ConfigError
from spacepose.data import samples as samples_module
from spacepose.data.augment import Photometric, apply_photometric, tone_curve
from spacepose.data.crop import (
    crop_affine,
    crop_footprint,
    crop_to_image,
    decode_reduction,
    image_to_crop,
    reduced_affine,
    warp_flow,
    warp_to_crop,
)
from spacepose.data.png import decode_png_window, encode_png
from spacepose.data.records import (
    Camera,
    DataError,
    Dataset,
    Frame,
    Sequence,
    extras_path,
)
from spacepose.data.samples import TripletDataset, frame_keypoints
from spacepose.data.triplets import Triplet, sample_triplets, sequence_triplets
from spacepose.geometry import project_points, quat_from_axis_angle

WIDTH, HEIGHT = 160, 120
K = np.array([[200.0, 0.0, 79.5], [0.0, 200.0, 59.5], [0.0, 0.0, 1.0]])
DIST = np.array([0.02, -0.01, 0.0005, -0.0003, 0.0])
HALF_EXTENT = np.array([0.5, 0.35, 0.25])  # the spacecraft: a box, metres
CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * HALF_EXTENT
# Keypoints well inside the box, so their projections lie well inside its silhouette.
KEYPOINTS_3D = 0.55 * CORNERS


def pose(i: int) -> tuple[np.ndarray, np.ndarray]:
    q = quat_from_axis_angle(np.array([0.3, 1.0, 0.2]), 0.4 + 0.06 * i)
    t = np.array([-0.5 + 0.08 * i, 0.3 - 0.05 * i, 4.0 + 0.02 * i])
    return q, t


def render(q: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Black space with the filled silhouette of the projected box (value 255), BGR uint8."""
    image = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    corners = project_points(q, t, CORNERS, K, DIST)
    hull = cv2.convexHull(np.round(corners * 16).astype(np.int32))
    cv2.fillConvexPoly(image, hull, (255, 255, 255), lineType=cv2.LINE_8, shift=4)
    return image


def make_dataset(root: Path, lengths=(12, 9), suffix=".png", keypoints_2d=False, bbox="silhouette",
                 encoder="opencv") -> Dataset:
    """Sequences of the box spacecraft; bbox: "silhouette" (its projected corners' box, as an
    annotation would give), "corner" (a fixed box on the upper-left) or None (no annotation);
    encoder: "opencv" (cv2.imwrite) or "spacepose" (the generator's PNG encoder)."""
    sequences = []
    for s, length in enumerate(lengths):
        name = f"RT{s:03d}"
        (root / "images" / name).mkdir(parents=True, exist_ok=True)
        frames = []
        for i in range(length):
            q, t = pose(i + 5 * s)
            path = root / "images" / name / f"img{i:03d}_{name}{suffix}"
            if encoder == "spacepose":
                path.write_bytes(encode_png(render(q, t), 1))
            else:
                cv2.imwrite(str(path), render(q, t))
            uv = project_points(q, t, KEYPOINTS_3D, K, DIST) if keypoints_2d else None
            corners = project_points(q, t, CORNERS, K, DIST)
            boxes = {"silhouette": np.concatenate([corners.min(0), corners.max(0)]), "corner": np.array([10.0, 10.0, 60.0, 50.0])}
            box = boxes.get(bbox)
            frames.append(Frame(path, name, i, 0.1 * i, q, t, keypoints_2d=uv, bbox=box))
        sequences.append(Sequence(name, frames))
    camera = Camera(K, DIST, WIDTH, HEIGHT)
    names = [f"kp{i}" for i in range(8)]
    return Dataset(root, "synthetic", camera, KEYPOINTS_3D, names, {"train": sequences}, root / "extras", 10.0)


def small_config(**augment) -> Config:
    cfg = Config()
    cfg.data.input_size = (64, 64)
    cfg.data.gap = 2
    cfg.data.edge_policy = "clamp"
    for key, value in augment.items():
        setattr(cfg.data.augment, key, value)
    return cfg


# ---------------------------------------------------------------- triplets


def test_skip_policy_drops_targets_without_both_neighbours():
    triplets = sequence_triplets(0, 10, (-3, 3), edge_policy="skip")
    assert [tr.target for tr in triplets] == [3, 4, 5, 6]
    assert all(tr.frames == (tr.target - 3, tr.target, tr.target + 3) and tr.target_slot == 1 for tr in triplets)
    assert sequence_triplets(0, 6, (-3, 3), edge_policy="skip") == []


def test_clamp_policy_keeps_edge_targets_with_clamped_neighbours():
    triplets = sequence_triplets(2, 10, (-3, 3), edge_policy="clamp")
    assert [tr.target for tr in triplets] == list(range(10))
    assert triplets[0] == Triplet(2, 0, (0, 0, 3), 1)
    assert triplets[1] == Triplet(2, 1, (0, 1, 4), 1)
    assert triplets[8] == Triplet(2, 8, (5, 8, 9), 1)
    assert triplets[0].neighbours == (0, 3)
    assert sequence_triplets(0, 1, (-7, 7), edge_policy="clamp") == [Triplet(0, 0, (0, 0, 0), 1)]


def test_causal_window_at_the_start_of_a_sequence_stays_causal():
    """[-14, -7]: frames t-14, t-7, t with t last; clamped at the start, never after t."""
    clamped = sequence_triplets(0, 20, (-14, -7), edge_policy="clamp")
    assert [tr.target for tr in clamped] == list(range(20))
    assert all(tr.target_slot == 2 and max(tr.frames) == tr.target for tr in clamped)
    assert clamped[0].frames == (0, 0, 0) and clamped[9].frames == (0, 2, 9) and clamped[19].frames == (5, 12, 19)
    skipped = sequence_triplets(0, 20, (-14, -7), edge_policy="skip")
    assert [tr.target for tr in skipped] == list(range(14, 20))  # no future frame needed: to the end
    assert sequence_triplets(0, 5, (-7,), edge_policy="clamp")[4] == Triplet(0, 4, (0, 4), 1)


def test_long_window_at_both_edges():
    long = sequence_triplets(0, 30, (-14, -7, 7, 14), edge_policy="clamp")
    assert long[0].frames == (0, 0, 0, 7, 14) and long[0].target_slot == 2
    assert long[29].frames == (15, 22, 29, 29, 29)
    assert long[10].neighbours == (0, 3, 17, 24)
    assert [tr.target for tr in sequence_triplets(0, 30, (-14, -7, 7, 14), edge_policy="skip")] == list(range(14, 16))
    with pytest.raises(ValueError, match="increasing"):
        sequence_triplets(0, 30, (7, -7))


def test_target_stride_and_single_frame_mode():
    assert [tr.target for tr in sequence_triplets(0, 20, (-7, 7), "skip", target_stride=2)] == [7, 9, 11]
    assert [tr.target for tr in sequence_triplets(0, 10, (-7, 7), "clamp", target_stride=4)] == [0, 4, 8]
    single = sequence_triplets(0, 20, (-7, 7), "skip", single_frame=True)
    assert [tr.target for tr in single] == list(range(7, 13))  # the same targets as the full model
    assert all(tr.frames == (tr.target,) * 3 for tr in single)
    with pytest.raises(ValueError, match="edge_policy"):
        sequence_triplets(0, 5, (-2, 2), "wrap")


def test_sample_triplets_spans_sequences():
    sequences = [Sequence("a", [None] * 5), Sequence("b", []), Sequence("c", [None] * 3)]
    triplets = sample_triplets(sequences, (-1, 1), edge_policy="skip")
    assert [(tr.sequence_index, tr.target) for tr in triplets] == [(0, 1), (0, 2), (0, 3), (2, 1)]


# ---------------------------------------------------------------- crop


def test_crop_round_trip_and_geometry():
    rng = np.random.default_rng(0)
    box = np.array([300.0, 200.0, 420.0, 260.0])
    for _ in range(20):
        affine = crop_affine(box, (256, 192), 1.2, rng.uniform(0.8, 1.2), tuple(rng.uniform(-0.1, 0.1, 2)), rng.uniform(-30, 30))
        assert affine.shape == (2, 3) and affine.dtype == np.float64
        points = rng.uniform(-100, 1400, (50, 2))
        assert np.abs(crop_to_image(image_to_crop(points, affine), affine) - points).max() < 1e-3
    plain = crop_affine(box, (256, 192), 1.2)
    # The box centre goes to the crop centre, the shorter crop side covers margin * max side.
    assert np.allclose(image_to_crop([[360.0, 230.0]], plain), [[95.5, 127.5]])
    assert np.isclose(plain[0, 0], 192 / (1.2 * 120)) and np.isclose(plain[0, 1], 0.0)
    corners = image_to_crop(np.array([[300.0, 200.0], [420.0, 260.0]]), plain)
    assert np.all(corners >= -0.5) and np.all(corners[:, 0] <= 191.5) and np.all(corners[:, 1] <= 255.5)
    with pytest.raises(ValueError, match="extent"):
        crop_affine(np.array([5.0, 5.0, 5.0, 5.0]), (64, 64), 1.2)


def blob_image(centre, sigma=3.0, size=(120, 160)):
    ys, xs = np.mgrid[0 : size[0], 0 : size[1]]
    blob = 250.0 * np.exp(-((xs - centre[0]) ** 2 + (ys - centre[1]) ** 2) / (2 * sigma**2))
    return np.repeat(np.round(blob).astype(np.uint8)[..., None], 3, axis=2)


def centroid(image):
    ys, xs = np.mgrid[0 : image.shape[0], 0 : image.shape[1]]
    weight = image[..., 0].astype(np.float64)
    return np.array([(weight * xs).sum(), (weight * ys).sum()]) / weight.sum()


def test_warp_uses_the_same_pixel_convention_as_the_keypoints():
    centre = np.array([70.3, 55.8])
    image = blob_image(centre)
    affine = crop_affine(np.array([50.0, 40.0, 90.0, 70.0]), (64, 64), 1.5, rotation_deg=17.0)
    crop = warp_to_crop(image, affine, (64, 64))
    assert np.abs(centroid(crop) - image_to_crop(centre[None], affine)[0]).max() < 0.05


def test_reduced_decode_matches_the_full_decode_geometry(tmp_path):
    centre = np.array([81.7, 60.2])
    path = tmp_path / "blob.png"
    cv2.imwrite(str(path), blob_image(centre, sigma=8.0))
    affine = crop_affine(np.array([40.0, 20.0, 120.0, 100.0]), (16, 16), 1.5)  # zoom 1/7.5
    factor, flag = decode_reduction(affine)
    assert (factor, flag) == (4, cv2.IMREAD_REDUCED_COLOR_4)
    reduced = cv2.imread(str(path), flag)
    assert reduced.shape[:2] == (30, 40)
    crop = warp_to_crop(reduced, reduced_affine(affine, factor), (16, 16))
    expected = image_to_crop(centre[None], affine)[0]
    assert np.abs(centroid(crop) - expected).max() < 0.05
    assert decode_reduction(crop_affine(np.array([40.0, 20.0, 120.0, 100.0]), (256, 256), 1.2))[0] == 1


def test_flow_is_resampled_and_its_vectors_transformed():
    flow = np.zeros((HEIGHT, WIDTH, 2), np.float32)
    flow[...] = (3.0, -2.0)
    valid = np.zeros((HEIGHT, WIDTH), bool)
    valid[30:90, 40:120] = True
    affine = crop_affine(np.array([40.0, 30.0, 120.0, 90.0]), (64, 64), 1.4, rotation_deg=30.0)
    crop_flow, crop_valid = warp_flow(flow, valid, affine, (64, 64))
    assert crop_flow.shape == (2, 64, 64) and crop_flow.dtype == np.float32 and crop_valid.shape == (64, 64)
    expected = affine[:, :2] @ np.array([3.0, -2.0])
    assert np.allclose(crop_flow[:, crop_valid].T, expected, atol=1e-4)
    # The flow moves crop points exactly as the affine moves image points.
    p = np.array([[60.0, 50.0]])
    assert np.allclose(image_to_crop(p, affine) + expected, image_to_crop(p + [3.0, -2.0], affine))
    back = crop_to_image(np.argwhere(crop_valid)[:, ::-1].astype(float), affine)
    assert np.all((back[:, 0] >= 39.0) & (back[:, 0] <= 120.0) & (back[:, 1] >= 29.0) & (back[:, 1] <= 90.0))
    assert 0.3 < crop_valid.mean() < 0.9 and not crop_flow[:, ~crop_valid].any()


# ---------------------------------------------------------------- augmentation


def test_photometric_is_shared_but_noise_is_per_frame():
    rng = np.random.default_rng(0)
    base = (np.arange(64 * 64 * 3) % 251).astype(np.uint8).reshape(64, 64, 3)
    frames = [base, base.copy()]
    clean = apply_photometric(frames, Photometric(gamma=0.8, contrast=1.1, brightness=0.05), rng)
    assert np.array_equal(clean[0], clean[1]) and not np.array_equal(clean[0], base)
    noisy = apply_photometric(frames, Photometric(noise_std=0.02), rng)
    difference = noisy[0].astype(int) - noisy[1].astype(int)
    assert not np.array_equal(noisy[0], noisy[1])
    assert np.std(difference) == pytest.approx(np.sqrt(2) * 0.02 * 255, rel=0.15)
    identity = tone_curve(Photometric(), 0.3)
    assert np.array_equal(identity, np.arange(256))


def test_brightness_is_an_exposure_gain():
    """A darker exposure scales every level (black stays black, dim pixels stay visible); a
    brighter one scales them up and saturates only the top."""
    x = np.arange(256)
    darker = tone_curve(Photometric(brightness=-0.2), 0.05).astype(int)
    assert darker[0] == 0 and np.all(darker[1:] <= x[1:]) and np.all(darker[3:] > 0)
    assert np.abs(darker - np.rint(0.8 * x)).max() <= 1
    brighter = tone_curve(Photometric(brightness=0.2), 0.05).astype(int)
    assert brighter[0] == 0 and brighter[100] == 120 and brighter[255] == 255


# ---------------------------------------------------------------- dataset


def test_sample_matches_the_contract_and_collates(tmp_path):
    dataset = make_dataset(tmp_path)
    cfg = small_config()
    data = TripletDataset(dataset, "train", cfg, train=True)
    assert len(data) == 12 + 9
    item = data[3]
    expected = {
        "images": (torch.uint8, (3, 3, 64, 64)),
        "heatmaps": (torch.float32, (3, 8, 16, 16)),
        "weights": (torch.float32, (3, 8)),
        "affine": (torch.float64, (2, 3)),
        "keypoints": (torch.float32, (8, 2)),
        "visibility": (torch.bool, (8,)),
        "q": (torch.float64, (4,)),
        "t": (torch.float64, (3,)),
        "sequence_index": (torch.int64, ()),
        "frame_index": (torch.int64, ()),
        "sample_index": (torch.int64, ()),
    }
    assert set(item) == set(expected)
    for key, (dtype, shape) in expected.items():
        assert item[key].dtype == dtype and tuple(item[key].shape) == shape, key
    frame = dataset.splits["train"][0].frames[3]
    assert int(item["frame_index"]) == 3 and int(item["sequence_index"]) == 0
    assert np.allclose(item["q"].numpy(), frame.q) and np.allclose(item["t"].numpy(), frame.t)
    # Keypoints: the distorted projection, through the sample's affine.
    uv = project_points(frame.q, frame.t, KEYPOINTS_3D, K, DIST)
    assert np.allclose(item["keypoints"].numpy(), image_to_crop(uv, item["affine"].numpy()), atol=1e-4)
    batch = default_collate([data[0], data[15]])
    assert batch["images"].shape == (2, 3, 3, 64, 64) and batch["frame_index"].tolist() == [0, 3]


def test_three_frames_share_the_affine(tmp_path):
    dataset = make_dataset(tmp_path, lengths=(3,))
    frames = dataset.splits["train"][0].frames
    same = render(*pose(1))
    for frame in frames:  # three files, one picture
        cv2.imwrite(str(frame.image_path), same)
    cfg = small_config(noise_std=0.0)
    cfg.data.gap = 1
    data = TripletDataset(dataset, "train", cfg, train=True)
    for seed in range(5):
        images = data.sample(1, np.random.default_rng(seed))["images"]
        assert images[1].float().mean() > 5  # the spacecraft is in view
        assert torch.equal(images[0], images[1]) and torch.equal(images[1], images[2])


def test_augmented_keypoints_stay_on_the_spacecraft(tmp_path):
    dataset = make_dataset(tmp_path)
    cfg = small_config()
    data = TripletDataset(dataset, "train", cfg, train=True)
    checked = 0
    for seed in range(40):
        index = seed % len(data)
        item = data.sample(index, np.random.default_rng(seed))
        images = item["images"].numpy()
        affine = item["affine"].numpy()
        triplet = data.triplets[index]
        sequence = dataset.splits["train"][triplet.sequence_index]
        for slot, position in enumerate(triplet.frames):
            keypoints = image_to_crop(frame_keypoints(sequence.frames[position], dataset)[0], affine)
            pixels = np.round(keypoints).astype(int)
            inside = np.all((pixels >= 0) & (pixels < 64), axis=1)
            values = images[slot][:, pixels[inside, 1], pixels[inside, 0]]  # (3, K)
            assert np.all(values.mean(axis=0) > 110), (seed, slot)
            assert np.mean(images[slot].mean(axis=0) < 90) > 0.15  # the crop shows space too
            checked += int(inside.sum())
            # The whole silhouette, redrawn in crop coordinates, matches the bright pixels
            # everywhere but a 2-px band along its outline (bilinear edges, blur).
            frame = sequence.frames[position]
            outline = image_to_crop(project_points(frame.q, frame.t, CORNERS, K, DIST), affine)
            mask = np.zeros((64, 64), np.uint8)
            cv2.fillConvexPoly(mask, cv2.convexHull(np.round(outline * 16).astype(np.int32)), 1, shift=4)
            band = cv2.dilate(mask, np.ones((5, 5), np.uint8)) != cv2.erode(mask, np.ones((5, 5), np.uint8))
            bright = images[slot].mean(axis=0) > 100
            assert np.mean((bright != mask.astype(bool)) & ~band) < 0.003, (seed, slot)
        weighted = item["keypoints"].numpy()[item["weights"][1].numpy() > 0]
        assert np.all((weighted >= -0.5) & (weighted < 63.5))
    assert checked > 40 * 3 * 6


def test_weights_are_zero_outside_the_crop_and_for_ignored_occluded_keypoints(tmp_path):
    dataset = make_dataset(tmp_path, lengths=(5,), bbox="corner")  # box = the upper-left corner only
    frames = dataset.splits["train"][0].frames
    visible = np.ones(8, bool)
    visible[[1, 6]] = False
    frames[2] = Frame(frames[2].image_path, frames[2].sequence, 2, 0.2, frames[2].q, frames[2].t, visibility=visible, bbox=frames[2].bbox)
    cfg = small_config()
    cfg.data.heatmap.occluded_targets = "ignore"
    data = TripletDataset(dataset, "train", cfg, train=False)
    item = data[2]
    keypoints = item["keypoints"].numpy()
    inside = np.all((keypoints >= -0.5) & (keypoints < 63.5), axis=1)
    assert 0 < inside.sum() < 8  # the box cuts the spacecraft
    assert np.array_equal(item["weights"][1].numpy() > 0, inside & visible)
    assert np.array_equal(item["visibility"].numpy(), visible)
    for n in np.flatnonzero(item["weights"][1].numpy() == 0):
        assert not item["heatmaps"][1, n].any()


def test_default_visibility_is_false_outside_the_image(tmp_path):
    dataset = make_dataset(tmp_path, lengths=(2,))
    frame = dataset.splits["train"][0].frames[0]
    far = Frame(frame.image_path, frame.sequence, 0, 0.0, frame.q, np.array([1.5, 0.0, 4.0]))
    keypoints, visibility = frame_keypoints(far, dataset)
    assert np.array_equal(visibility, (keypoints[:, 0] < WIDTH - 0.5) & (keypoints[:, 0] >= -0.5))
    assert 0 < visibility.sum() < 8
    behind = Frame(frame.image_path, frame.sequence, 0, 0.0, frame.q, np.array([0.0, 0.0, -4.0]))
    keypoints, visibility = frame_keypoints(behind, dataset)
    assert np.isnan(keypoints).all() and not visibility.any()


def test_stored_keypoints_are_preferred_over_projection(tmp_path):
    dataset = make_dataset(tmp_path, lengths=(3,), keypoints_2d=True)
    frame = dataset.splits["train"][0].frames[1]
    moved = frame.keypoints_2d + np.array([2.0, -1.0])
    dataset.splits["train"][0].frames[1] = Frame(frame.image_path, frame.sequence, 1, 0.1, frame.q, frame.t, keypoints_2d=moved)
    keypoints, _ = frame_keypoints(dataset.splits["train"][0].frames[1], dataset)
    assert np.allclose(keypoints, moved)


def test_neighbour_targets_motion_aware_or_plain(tmp_path):
    dataset = make_dataset(tmp_path, lengths=(8,))
    cfg = small_config()
    cfg.data.heatmap.motion_threshold = 0.0
    cfg.data.heatmap.elongation = 0.5
    motion = TripletDataset(dataset, "train", cfg, train=False)[4]
    affine = motion["affine"].numpy()
    frames = dataset.splits["train"][0].frames
    standard, codec = samples_module.build_codecs(cfg)
    k_t = image_to_crop(frame_keypoints(frames[4], dataset)[0], affine)
    k_prev = image_to_crop(frame_keypoints(frames[2], dataset)[0], affine)
    expected_prev, _ = codec.encode(k_t, np.ones(8, bool), k_prev - k_t)
    assert np.allclose(motion["heatmaps"][0].numpy(), expected_prev)
    assert np.allclose(motion["heatmaps"][1].numpy(), standard.encode(k_t, np.ones(8, bool))[0])
    cfg.data.heatmap.neighbour_target = "neighbour"
    plain = TripletDataset(dataset, "train", cfg, train=False)[4]
    assert np.allclose(plain["heatmaps"][0].numpy(), standard.encode(k_prev, np.ones(8, bool))[0])
    assert not np.allclose(plain["heatmaps"][0].numpy(), motion["heatmaps"][0].numpy())


def test_each_neighbour_of_a_causal_window_gets_its_motion_aware_target(tmp_path):
    """data.offsets=[-4, -2]: frames t-4, t-2, t; H_t at the last slot, each neighbour's ellipse
    along t's displacement to that neighbour; the cached batch path gives the same targets."""
    from spacepose.data.cache import CachedTriplets

    dataset = make_dataset(tmp_path, lengths=(8,))
    cfg = small_config()
    cfg.data.offsets = (-4, -2)
    cfg.data.heatmap.motion_threshold = 0.0
    cfg.data.heatmap.elongation = 0.5
    samples = TripletDataset(dataset, "train", cfg, train=False)
    item = samples[6]
    assert item["images"].shape == (3, 3, 64, 64) and item["heatmaps"].shape[:2] == (3, 8)
    assert item["weights"].shape == (3, 8)
    affine = item["affine"].numpy()
    frames = dataset.splits["train"][0].frames
    standard, codec = samples_module.build_codecs(cfg)
    crop = {i: image_to_crop(frame_keypoints(frames[i], dataset)[0], affine) for i in (2, 4, 6)}
    assert np.allclose(item["heatmaps"][2].numpy(), standard.encode(crop[6], np.ones(8, bool))[0])
    for slot, neighbour in ((0, 2), (1, 4)):
        expected, _ = codec.encode(crop[6], np.ones(8, bool), crop[neighbour] - crop[6])
        assert np.allclose(item["heatmaps"][slot].numpy(), expected)
    assert np.allclose(item["keypoints"].numpy(), crop[6], atol=1e-4)
    cached = CachedTriplets.build(samples).batch(torch.tensor([6]), None)
    torch.testing.assert_close(cached["heatmaps"][0], item["heatmaps"], atol=2e-3, rtol=0)
    assert torch.equal(cached["images"][0, 2], item["images"][2]) or \
        (cached["images"][0, 2].int() - item["images"][2].int()).abs().max() <= 1


def test_single_frame_mode_reads_one_image(tmp_path, monkeypatch):
    dataset = make_dataset(tmp_path, lengths=(8,))
    cfg = small_config()
    cfg.model.motion_aware = False
    data = TripletDataset(dataset, "train", cfg, train=True)
    assert data.single_frame
    calls = []
    original = samples_module.read_image_window
    monkeypatch.setattr(samples_module, "read_image_window", lambda path, *a, **k: calls.append(path) or original(path, *a, **k))
    item = data.sample(5, np.random.default_rng(0))
    assert len(calls) == 1
    assert torch.equal(item["images"][0], item["images"][1]) and torch.equal(item["images"][2], item["images"][1])
    assert torch.equal(item["heatmaps"][0], item["heatmaps"][1]) and torch.equal(item["heatmaps"][2], item["heatmaps"][1])
    calls.clear()
    TripletDataset(dataset, "train", cfg, train=False, single_frame=False).sample(5)
    assert len(calls) == 3


def test_window_decoded_samples_equal_full_decodes(tmp_path):
    """The generator's PNGs are decoded only down to the crop's window; the crops are those of
    the full frames (to the interpolation's rounding)."""
    dataset = make_dataset(tmp_path, lengths=(6,), encoder="spacepose")
    data = TripletDataset(dataset, "train", small_config(), train=True)
    partial = 0
    for index in range(len(data)):
        frame = dataset.splits["train"][0].frames[data.triplets[index].target]
        no_photometric = data.sample(index, None)
        rows, columns = crop_footprint([no_photometric["affine"].numpy()], data.input_size)
        assert decode_png_window(frame.image_path.read_bytes(), rows, columns) is not None  # the fast path
        partial += rows[1] < HEIGHT
        full = warp_to_crop(cv2.imread(str(frame.image_path)), no_photometric["affine"].numpy(), data.input_size)
        difference = no_photometric["images"][1].numpy().transpose(1, 2, 0)[..., ::-1].astype(int) - full
        assert np.abs(difference).max() <= 1
    assert partial > 0  # some crops end above the last row: those rows were never inflated


def test_reduced_jpeg_decode_keeps_the_crop_in_place(tmp_path, monkeypatch):
    dataset = make_dataset(tmp_path, lengths=(4,), suffix=".jpg")
    flags = []
    original = samples_module.read_image
    monkeypatch.setattr(samples_module, "read_image", lambda path, flag=cv2.IMREAD_COLOR: flags.append(flag) or original(path, flag))
    cfg = small_config()
    cfg.data.input_size = (16, 16)  # zoom ~1/4: reduced decode applies
    item = TripletDataset(dataset, "train", cfg, train=False)[1]
    affine = item["affine"].numpy()
    assert decode_reduction(affine)[0] == 4 and flags == [cv2.IMREAD_REDUCED_COLOR_4] * 3
    # The whole silhouette of frame t is in its crop, and an affine maps centroids to centroids.
    full_image = cv2.imread(str(dataset.splits["train"][0].frames[1].image_path))
    expected = image_to_crop(centroid(full_image)[None], affine)[0]
    # A reduced decode without the (r - 1) / 2 centre offset would be ~0.35 crop px off.
    assert np.abs(centroid(item["images"][1].numpy().transpose(1, 2, 0)) - expected).max() < 0.1


def test_worker_loading_is_reproducible(tmp_path):
    dataset = make_dataset(tmp_path)
    data = TripletDataset(dataset, "train", small_config(), train=True)

    def batches(seed):
        loader = DataLoader(data, batch_size=4, shuffle=True, num_workers=2, generator=torch.Generator().manual_seed(seed))
        return [batch for _, batch in zip(range(3), loader)]

    first, second, other = batches(7), batches(7), batches(8)
    for a, b in zip(first, second):
        for key in a:
            assert torch.equal(a[key], b[key]), key
    assert not all(torch.equal(a["images"], b["images"]) for a, b in zip(first, other))


def test_flow_extras_are_cropped_with_the_affine(tmp_path):
    dataset = make_dataset(tmp_path, lengths=(6,))
    cfg = small_config()
    frames = dataset.splits["train"][0].frames
    valid = np.zeros((HEIGHT, WIDTH), bool)
    valid[20:100, 30:130] = True
    for frame in frames:
        for distance in (1, 2):
            for direction, sign in (("prev", -1.0), ("next", 1.0)):
                path = extras_path(dataset.extras_root, frame, "flow", distance, direction)
                path.parent.mkdir(parents=True, exist_ok=True)
                flow = np.broadcast_to(np.float32([sign * 2.0 * distance, 1.0]), (HEIGHT, WIDTH, 2))
                np.savez(path, flow=flow, valid=valid)
    data = TripletDataset(dataset, "train", cfg, train=True, with_flow=True)
    item = data.sample(0, np.random.default_rng(1))  # target 0: prev is itself, next is 2 frames on
    assert item["flow"].shape == (2, 2, 64, 64) and item["flow_valid"].shape == (2, 64, 64)
    linear = item["affine"].numpy()[:, :2]
    assert not item["flow"][0].any() and item["flow_valid"][0].all()
    flow_next = item["flow"][1].numpy()[:, item["flow_valid"][1].numpy()].T
    assert np.allclose(flow_next, linear @ np.array([4.0, 1.0]), atol=1e-4)
    item = data.sample(1, np.random.default_rng(1))  # prev clamped to 1 frame back
    flow_prev = item["flow"][0].numpy()[:, item["flow_valid"][0].numpy()].T
    assert np.allclose(flow_prev, item["affine"].numpy()[:, :2] @ np.array([-2.0, 1.0]), atol=1e-4)
    path = extras_path(dataset.extras_root, frames[3], "flow", 2, "next")
    path.unlink()
    with pytest.raises(DataError, match=str(path.name)):
        data.sample(3)


def test_unlabelled_frames_need_a_box(tmp_path):
    dataset = make_dataset(tmp_path, lengths=(3,))
    sequence = dataset.splits["train"][0]
    sequence.frames = [Frame(f.image_path, f.sequence, f.index, f.timestamp) for f in sequence.frames]
    with pytest.raises(DataError, match="pass boxes"):
        TripletDataset(dataset, "train", small_config(), train=False)[1]
    boxes = {(0, 1): np.array([50.0, 30.0, 110.0, 90.0])}
    item = TripletDataset(dataset, "train", small_config(), train=False, boxes=boxes)[1]
    assert torch.isnan(item["keypoints"]).all() and torch.isnan(item["q"]).all()
    assert not item["weights"].any() and not item["heatmaps"].any()
    assert item["images"].float().mean() > 5


def test_bad_inputs_raise_clear_errors(tmp_path):
    dataset = make_dataset(tmp_path, lengths=(3,))
    frames = dataset.splits["train"][0].frames
    frames[2].image_path.write_bytes(b"not a png")
    data = TripletDataset(dataset, "train", small_config(), train=False)
    with pytest.raises(DataError, match=frames[2].image_path.name):
        data[1]
    cfg = small_config()
    cfg.num_keypoints = 11
    with pytest.raises(ConfigError, match="num_keypoints"):
        TripletDataset(dataset, "train", cfg, train=False)
    small = Dataset(dataset.root, "synthetic", Camera(K, DIST, 320, 240), KEYPOINTS_3D, [], dataset.splits)
    with pytest.raises(DataError, match="camera"):
        TripletDataset(small, "train", small_config(), train=False)[0]
