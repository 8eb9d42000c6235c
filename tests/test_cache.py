"""Cached training samples: the same samples as TripletDataset, augmented batch-wise with the same laws."""

import numpy as np
import pytest
import torch
from test_samples import make_dataset, small_config

from spacepose.config import AugmentConfig, ConfigError
from spacepose.data.augment import apply_photometric_batch
from spacepose.data.cache import (
    CachedTriplets,
    MaterializedSamples,
    cache_bytes,
    context_size,
)
from spacepose.data.crop import (
    crop_affine,
    crop_affine_batch,
    image_to_crop,
    warp_batch,
    warp_to_crop,
)
from spacepose.data.samples import TripletDataset, frame_keypoints
from spacepose.heatmaps import HeatmapCodec, MotionAwareHeatmapCodec

GEOMETRY_ONLY = dict(gamma=0.0, contrast=0.0, brightness=0.0, noise_std=0.0, blur_prob=0.0)


def test_unaugmented_batch_equals_the_per_sample_path(tmp_path):
    dataset = make_dataset(tmp_path)
    for single_frame in (False, True):
        cfg = small_config()
        samples = TripletDataset(dataset, "train", cfg, train=False, single_frame=single_frame)
        cache = CachedTriplets.build(samples)
        indices = torch.tensor([0, 3, 11, 20])
        batch = cache.batch(indices, generator=None)
        for row, index in enumerate(indices.tolist()):
            expected = samples.sample(index)
            for key, value in expected.items():
                assert batch[key][row].dtype == value.dtype, key
                # Context and crop share the pixel grid up to a whole-pixel shift: exact copies.
                assert torch.allclose(batch[key][row].double(), value.double(), atol=1e-6), (key, single_frame)


def test_augmented_batch_is_the_full_image_warped_by_its_affine(tmp_path):
    dataset = make_dataset(tmp_path)
    cfg = small_config(rotation_deg=180.0, scale=0.2, shift=0.1, **GEOMETRY_ONLY)
    samples = TripletDataset(dataset, "train", cfg, train=True)
    cache = CachedTriplets.build(samples)
    indices = torch.arange(len(samples))
    batch = cache.batch(indices, torch.Generator().manual_seed(0))
    turned = 0
    for row, index in enumerate(indices.tolist()):
        affine = batch["affine"][row].numpy()
        linear = affine[:, :2] / np.sqrt(abs(np.linalg.det(affine[:, :2])))
        turned += abs(linear[0, 1]) > 0.5
        triplet = samples.triplets[index]
        sequence = samples.sequences[triplet.sequence_index]
        for slot, position in enumerate(triplet.frames):
            frame = sequence.frames[position]
            direct = warp_to_crop(samples.read_frame(frame), affine, (64, 64))[..., ::-1].transpose(2, 0, 1)
            got = batch["images"][row, slot].numpy().astype(int)
            # Two bilinear resamplings against one: edges differ a little, nothing else.
            assert np.mean(np.abs(got - direct) > 60) < 0.02, (index, slot)
        keypoints = image_to_crop(frame_keypoints(sequence.frames[triplet.target], dataset)[0], affine)
        assert np.allclose(batch["keypoints"][row].numpy(), keypoints, atol=1e-4)
    assert turned > len(indices) // 4  # rotations were really drawn


def test_heatmap_targets_follow_the_augmented_keypoints(tmp_path):
    dataset = make_dataset(tmp_path)
    cfg = small_config(rotation_deg=90.0)
    cache = CachedTriplets.build(TripletDataset(dataset, "train", cfg, train=True))
    batch = cache.batch(torch.arange(8), torch.Generator().manual_seed(1))
    codec = HeatmapCodec((64, 64), 4, 2.0, "dark")
    decoded, _ = codec.decode(batch["heatmaps"][:, 1])
    keep = batch["weights"][:, 1].numpy() > 0
    assert keep.sum() > 20
    assert np.abs(decoded - batch["keypoints"].numpy())[keep].max() < 0.5


def test_batches_are_reproducible_and_resume_mid_epoch(tmp_path):
    dataset = make_dataset(tmp_path)
    cache = CachedTriplets.build(TripletDataset(dataset, "train", small_config(), train=True))
    order = list(range(len(cache)))[::-1]
    first = list(cache.batches(order, 4, seed=5))
    again = list(cache.batches(order, 4, seed=5))
    resumed = list(cache.batches(order[8:], 4, seed=5, first_batch=2))
    assert len(first) == len(order) // 4
    assert all(torch.equal(a["images"], b["images"]) for a, b in zip(first, again))
    assert all(torch.equal(a["images"], b["images"]) for a, b in zip(first[2:], resumed))
    other = next(cache.batches(order, 4, seed=6))
    assert not torch.equal(other["images"], first[0]["images"])


def test_cache_refuses_to_exceed_its_memory_limit(tmp_path):
    dataset = make_dataset(tmp_path)
    cfg = small_config()
    cfg.data.cache_max_gb = 1e-4
    samples = TripletDataset(dataset, "train", cfg, train=True)
    assert context_size(cfg) == (128, 128)
    assert cache_bytes(len(samples), 3, cfg) == len(samples) * 3 * 3 * 128 * 128
    with pytest.raises(ConfigError, match="cache_max_gb"):
        CachedTriplets.build(samples)


def test_batch_crop_affine_and_warp_match_opencv():
    box = np.array([10.0, 20.0, 80.0, 60.0])
    expected = crop_affine(box, (64, 48), 1.2, 1.1, (0.05, -0.02), 33.0)
    got = crop_affine_batch(torch.tensor(box)[None], (64, 48), 1.2, torch.tensor([1.1], dtype=torch.float64),
                            torch.tensor([[0.05, -0.02]], dtype=torch.float64), torch.tensor([33.0], dtype=torch.float64))
    assert np.allclose(got[0].numpy(), expected, atol=1e-12)
    rng = np.random.default_rng(0)
    image = np.kron(rng.integers(0, 255, (25, 30, 3)), np.ones((4, 4, 1))).astype(np.uint8)
    direct = warp_to_crop(image, expected, (64, 48)).astype(float)
    batched = warp_batch(torch.tensor(image).permute(2, 0, 1)[None].float(), got, (64, 48))[0].permute(1, 2, 0).numpy()
    assert np.abs(direct - batched).max() <= 1.0  # OpenCV interpolates in fixed point


def test_batch_photometric_keeps_repeated_frames_identical():
    cfg = AugmentConfig(blur_prob=1.0, noise_std=0.05)
    images = torch.rand(6, 3, 3, 16, 16)
    images[:, 0] = images[:, 1]
    same = torch.tensor([[True, True, False]] * 6)
    out = apply_photometric_batch(images, same, cfg, torch.Generator().manual_seed(0))
    assert torch.equal(out[:, 0], out[:, 1])
    assert not torch.equal(out[:, 2], out[:, 1])
    assert out.min() >= 0 and out.max() <= 1
    none = AugmentConfig(gamma=0.0, contrast=0.0, brightness=0.0, noise_std=0.0, blur_prob=0.0)
    assert torch.allclose(apply_photometric_batch(images, same, none, torch.Generator()), images, atol=1e-5)


def test_batch_heatmap_encoders_equal_the_per_sample_ones():
    rng = np.random.default_rng(0)
    keypoints = rng.uniform(-5, 70, (5, 8, 2))
    visibility = rng.random((5, 8)) > 0.2
    displacement = rng.normal(0, 10, (5, 8, 2))
    keypoints[0, 0] = np.nan
    displacement[1, 1] = 0.5  # below the motion threshold: circular
    displacement[2, 2] = np.nan  # unknown motion: weight 0
    standard = HeatmapCodec((64, 64), 4, 2.0)
    motion = MotionAwareHeatmapCodec((64, 64), 4, 2.0)
    maps, weights = standard.encode_batch(torch.tensor(keypoints), torch.tensor(visibility))
    for i in range(5):
        m, w = standard.encode(keypoints[i], visibility[i])
        assert np.array_equal(maps[i].numpy(), m) and np.array_equal(weights[i].numpy(), w)
    maps, weights = motion.encode_batch(torch.tensor(keypoints), torch.tensor(visibility), torch.tensor(displacement))
    for i in range(5):
        m, w = motion.encode(keypoints[i], visibility[i], displacement[i])
        assert np.allclose(maps[i].numpy(), m, atol=1e-7) and np.array_equal(weights[i].numpy(), w)


def test_materialized_samples_return_the_same_items(tmp_path):
    dataset = make_dataset(tmp_path)
    samples = TripletDataset(dataset, "train", small_config(), train=False)
    stored = MaterializedSamples(samples, batch_size=7)
    assert len(stored) == len(samples)
    for index in (0, 9, len(samples) - 1):
        expected = samples[index]
        assert all(torch.equal(stored[index][k], v) for k, v in expected.items())


def test_occluded_keypoints_follow_the_configured_policy(tmp_path):
    """Self-occluded (labelled, not visible) keypoints: "ignore" gives no map and weight 0, "draw" a
    map and weight 1, "empty" no map and weight 1; visible ones get a map and weight 1 always. The
    per-sample and cached paths agree, and the sample's ``visibility`` (what PCK counts) stays the
    label's."""
    import dataclasses

    dataset = make_dataset(tmp_path, lengths=(8,))
    frames = dataset.splits["train"][0].frames
    hidden = np.zeros(8, bool)
    hidden[[1, 6]] = True
    for i, frame in enumerate(frames):
        keypoints, visible = frame_keypoints(frame, dataset)
        frames[i] = dataclasses.replace(frame, keypoints_2d=keypoints, visibility=visible & ~hidden)
    expected = {"ignore": (0.0, False), "draw": (1.0, True), "empty": (1.0, False)}
    for policy, (weight, peaked) in expected.items():
        cfg = small_config()
        cfg.data.heatmap.occluded_targets = policy
        samples = TripletDataset(dataset, "train", cfg, train=False)
        sample = samples.sample(4)
        assert torch.all(sample["weights"][:, hidden] == weight) and torch.all(sample["weights"][:, ~hidden] == 1.0)
        peaks = sample["heatmaps"].flatten(2).amax(dim=2)  # (3, N)
        assert bool((peaks[:, hidden] > 0.9).all()) if peaked else bool((peaks[:, hidden] == 0).all())
        assert bool((peaks[:, ~hidden] > 0.9).all())
        assert not sample["visibility"][hidden].any()
        batch = CachedTriplets.build(samples).batch(torch.tensor([4]), generator=None)
        for key in ("heatmaps", "weights", "visibility"):
            assert torch.allclose(batch[key][0].double(), sample[key].double(), atol=1e-6), (key, policy)
