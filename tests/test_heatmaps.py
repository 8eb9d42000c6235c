"""Heatmap codecs: coordinate mapping, standard and motion-aware encoding, argmax / DARK decoding."""

import numpy as np
import pytest
import torch

from spacepose.config import Config
from spacepose.heatmaps import (
    HeatmapCodec,
    MotionAwareHeatmapCodec,
    build_codecs,
    gaussian_maps,
    heatmap_to_input,
    input_to_heatmap,
)

INPUT = (256, 192)  # (H, W): non-square on purpose; heatmaps (64, 48)


def random_keypoints(rng, n, margin_hm=7.0, stride=4, size=INPUT):
    """Sub-pixel keypoints in crop px whose heatmap centres keep ``margin_hm`` from the map border."""
    h, w = size[0] // stride, size[1] // stride
    x_hm = rng.uniform(margin_hm, w - 1 - margin_hm, n)
    y_hm = rng.uniform(margin_hm, h - 1 - margin_hm, n)
    return heatmap_to_input(np.stack([x_hm, y_hm], axis=1), stride)


def second_moments(heatmap):
    """Mean (2,) and covariance (2, 2) of a map seen as a distribution over pixel centres."""
    h, w = heatmap.shape
    ys, xs = np.mgrid[0:h, 0:w]
    p = heatmap / heatmap.sum()
    mean = np.array([(p * xs).sum(), (p * ys).sum()])
    dx, dy = xs - mean[0], ys - mean[1]
    cov = np.array([[(p * dx * dx).sum(), (p * dx * dy).sum()], [(p * dx * dy).sum(), (p * dy * dy).sum()]])
    return mean, cov


def test_coordinate_mapping_aligns_pixel_centres():
    # The centre of the first 4x4 block of crop pixels (1.5) is the centre of heatmap pixel 0.
    assert np.allclose(input_to_heatmap([[1.5, 5.5]], 4), [[0.0, 1.0]])
    # The crop's outer edge -0.5 is the map's outer edge -0.5.
    assert np.allclose(input_to_heatmap([[-0.5, 255.5]], 4), [[-0.5, 63.5]])
    points = np.random.default_rng(0).uniform(-10, 300, (50, 2))
    assert np.allclose(heatmap_to_input(input_to_heatmap(points, 4), 4), points)


def test_standard_map_is_an_unnormalised_gaussian_at_the_subpixel_centre():
    codec = HeatmapCodec(INPUT, stride=4, sigma=2.0)
    centre_hm = np.array([20.3, 30.7])
    maps, weights = codec.encode(heatmap_to_input(centre_hm[None], 4), np.array([True]))
    assert maps.shape == (1, 64, 48) and maps.dtype == np.float32 and weights.tolist() == [1.0]
    ys, xs = np.mgrid[0:64, 0:48]
    d2 = (xs - centre_hm[0]) ** 2 + (ys - centre_hm[1]) ** 2
    expected = np.where(d2 <= 36.0, np.exp(-d2 / 8.0), 0.0)
    assert np.allclose(maps[0], expected, atol=1e-6)
    assert maps[0][d2 > 36.0].max() == 0.0  # 3-sigma support
    # Unnormalised with peak 1: the mass is ~2 pi sigma^2 (minus the 1.1% beyond 3 sigma).
    assert maps[0].sum() == pytest.approx(2 * np.pi * 4.0 * (1 - np.exp(-4.5)), rel=0.01)


def test_weights_are_zero_for_invisible_nan_and_out_of_map_keypoints():
    codec = HeatmapCodec(INPUT, stride=4, sigma=2.0)
    keypoints = np.array([[50.0, 60.0], [70.0, 80.0], [-3.0, 100.0], [100.0, 256.5], [np.nan, 5.0], [191.4, 255.4]])
    visibility = np.array([True, False, True, True, True, True])
    maps, weights = codec.encode(keypoints, visibility)
    assert weights.tolist() == [1.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    assert maps[0].max() > 0.9 and maps[5].max() > 0.5
    assert not maps[1:5].any()


def test_argmax_round_trip_is_within_half_a_heatmap_pixel():
    rng = np.random.default_rng(1)
    codec = HeatmapCodec(INPUT, stride=4, sigma=2.0, decode_method="argmax")
    keypoints = random_keypoints(rng, 400, margin_hm=0.0)
    maps, _ = codec.encode(keypoints, np.ones(400, bool))
    decoded, confidence = codec.decode(maps)
    assert decoded.dtype == np.float64 and decoded.shape == (400, 2)
    error_hm = np.abs(decoded - keypoints) / 4
    assert error_hm.max() <= 0.5 + 1e-9
    # Argmax returns heatmap pixel centres.
    assert np.allclose(input_to_heatmap(decoded, 4), np.round(input_to_heatmap(decoded, 4)))
    assert np.all(confidence > np.exp(-0.25)) and np.all(confidence <= 1.0)


def test_dark_round_trip_is_within_a_tenth_of_a_pixel():
    rng = np.random.default_rng(2)
    codec = HeatmapCodec(INPUT, stride=4, sigma=2.0, decode_method="dark")
    keypoints = random_keypoints(rng, 400, margin_hm=1.0)
    maps, _ = codec.encode(keypoints, np.ones(400, bool))
    decoded, confidence = codec.decode(maps)
    assert np.abs(decoded - keypoints).max() < 0.1  # crop px, i.e. 0.025 heatmap px
    assert np.all(confidence > np.exp(-0.25))


def test_dark_keeps_argmax_accuracy_at_the_border_and_on_empty_maps():
    codec = HeatmapCodec(INPUT, stride=4, sigma=2.0, decode_method="dark")
    keypoints = heatmap_to_input(np.array([[0.2, 30.0], [-0.4, 63.3], [47.45, 10.6]]), 4)
    maps, weights = codec.encode(keypoints, np.ones(3, bool))
    assert weights.tolist() == [1.0, 1.0, 1.0]
    decoded, _ = codec.decode(maps)
    assert np.abs(decoded - keypoints).max() / 4 <= 0.5
    empty, confidence = codec.decode(np.zeros((2, 64, 48), np.float32))
    assert np.all(np.isfinite(empty)) and np.all(confidence == 0.0)


def test_decode_is_batched_and_takes_numpy_or_torch():
    rng = np.random.default_rng(3)
    codec = HeatmapCodec(INPUT, stride=4, sigma=2.0, decode_method="dark")
    keypoints = random_keypoints(rng, 2 * 3 * 5).reshape(2, 3, 5, 2)
    maps = np.stack([codec.encode(k, np.ones(5, bool))[0] for k in keypoints.reshape(6, 5, 2)]).reshape(2, 3, 5, 64, 48)
    from_numpy, conf_numpy = codec.decode(maps)
    from_torch, conf_torch = codec.decode(torch.from_numpy(maps).to(torch.bfloat16).float())
    half, _ = codec.decode(torch.from_numpy(maps).half())
    assert from_numpy.shape == (2, 3, 5, 2) and conf_numpy.shape == (2, 3, 5)
    assert np.allclose(from_numpy, keypoints, atol=0.1)
    assert np.abs(from_torch - keypoints).max() < 0.5 and np.abs(half - keypoints).max() < 0.5
    single, _ = codec.decode(maps[1, 2])
    assert np.allclose(single, from_numpy[1, 2])
    with pytest.raises(ValueError, match="shape"):
        codec.decode(np.zeros((5, 32, 32)))


def test_motion_ellipse_follows_the_displacement_and_grows_with_it():
    codec = MotionAwareHeatmapCodec(INPUT, stride=4, sigma=2.0, elongation=0.15, sigma_max=6.0, motion_threshold=1.0)
    centre = heatmap_to_input(np.array([[24.0, 32.0]]), 4)
    previous_major = 0.0
    for angle_deg in (0.0, 30.0, 75.0, 120.0, 200.0, 300.0):
        direction = np.array([np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))])
        for magnitude_hm in (4.0, 10.0):
            displacement = (direction * magnitude_hm * 4)[None]  # crop px
            maps, weights = codec.encode(centre, np.array([True]), displacement)
            assert weights.tolist() == [1.0]
            mean, cov = second_moments(maps[0])
            eigenvalues, eigenvectors = np.linalg.eigh(cov)
            major_axis = eigenvectors[:, 1]
            assert abs(abs(major_axis @ direction) - 1.0) < 1e-3, (angle_deg, magnitude_hm)
            assert np.allclose(mean, [24.0, 32.0], atol=1e-3)  # centred on frame t's keypoint
            # Across the motion the width stays sigma (second moment slightly reduced by the 3-sigma cut).
            assert np.sqrt(eigenvalues[0]) == pytest.approx(2.0, rel=0.06)
            assert eigenvalues[1] > eigenvalues[0]
    # The major axis grows with |d| and saturates at sigma_max.
    for magnitude_hm in (2.0, 5.0, 10.0, 20.0, 40.0, 80.0):
        maps, _ = codec.encode(centre, np.array([True]), np.array([[magnitude_hm * 4, 0.0]]))
        major = second_moments(maps[0])[1][0, 0]
        assert major >= previous_major - 1e-9
        previous_major = major
    expected_sigma = min(2.0 * (1 + 0.15 * 80.0), 6.0)
    assert np.sqrt(previous_major) == pytest.approx(expected_sigma, rel=0.06)
    sigma_major, _ = codec.ellipse(np.array([[5.0 * 4, 0.0], [80.0 * 4, 0.0]]))
    assert np.allclose(sigma_major, [2.0 * (1 + 0.15 * 5.0), 6.0])


def test_motion_map_below_threshold_equals_the_standard_map_exactly():
    standard = HeatmapCodec(INPUT, stride=4, sigma=2.0)
    motion = MotionAwareHeatmapCodec(INPUT, stride=4, sigma=2.0, motion_threshold=1.0)
    rng = np.random.default_rng(4)
    keypoints = random_keypoints(rng, 8)
    small = rng.normal(size=(8, 2))
    small = small / np.linalg.norm(small, axis=1, keepdims=True) * rng.uniform(0, 3.99, (8, 1))  # < 1 hm px
    visibility = np.array([True] * 7 + [False])
    standard_maps, standard_weights = standard.encode(keypoints, visibility)
    motion_maps, motion_weights = motion.encode(keypoints, visibility, small)
    assert np.array_equal(standard_maps, motion_maps)
    assert np.array_equal(standard_weights, motion_weights)
    # Just above the threshold the map is no longer circular.
    moved, _ = motion.encode(keypoints, visibility, np.tile([4.4, 0.0], (8, 1)))
    assert not np.array_equal(moved[:7], standard_maps[:7])


def test_motion_weights_need_a_known_displacement():
    motion = MotionAwareHeatmapCodec(INPUT, stride=4, sigma=2.0)
    keypoints = np.array([[50.0, 50.0], [100.0, 100.0]])
    maps, weights = motion.encode(keypoints, np.array([True, True]), np.array([[np.nan, np.nan], [8.0, 0.0]]))
    assert weights.tolist() == [0.0, 1.0]
    assert not maps[0].any()
    with pytest.raises(ValueError, match="displacement"):
        motion.encode(keypoints, np.array([True, True]), np.zeros((3, 2)))


def test_gaussian_maps_circular_case_matches_the_closed_form():
    maps = gaussian_maps(np.array([[3.25, 4.5]]), np.array([1.5]), np.array([1.5]), np.array([[1.0, 0.0]]), (10, 12))
    ys, xs = np.mgrid[0:10, 0:12]
    d2 = (xs - 3.25) ** 2 + (ys - 4.5) ** 2
    assert np.allclose(maps[0], np.where(d2 <= 9 * 2.25, np.exp(-d2 / (2 * 2.25)), 0.0), atol=1e-7)


def test_build_codecs_uses_the_config():
    cfg = Config()
    cfg.data.input_size = (128, 96)
    cfg.data.heatmap.sigma = 1.5
    cfg.data.heatmap.decode = "argmax"
    cfg.data.heatmap.sigma_max = 4.0
    standard, motion = build_codecs(cfg)
    assert standard.heatmap_size == (32, 24) == cfg.heatmap_size
    assert standard.sigma == motion.sigma == 1.5
    assert standard.decode_method == motion.decode_method == "argmax"
    assert isinstance(motion, MotionAwareHeatmapCodec) and motion.sigma_max == 4.0
    with pytest.raises(ValueError, match="divisible"):
        HeatmapCodec((130, 96), stride=4)
    with pytest.raises(ValueError, match="decode_method"):
        HeatmapCodec((128, 96), decode_method="soft")
