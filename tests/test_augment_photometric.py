"""The window ops of data.augment (style, colour cast, flare, vignetting, frame jitter, erasing, the
colour ops grayscale and chroma blur, random convolution) and the compression step (JPEG): off by default without a draw, one draw per window, the same law on the
per-sample and batch paths, and their config keys checked."""

import re

import numpy as np
import pytest
import torch
from test_samples import make_dataset, small_config

from spacepose.config import AugmentConfig, ConfigError, load_config
from spacepose.data.augment import (
    Photometric,
    apply_photometric,
    apply_photometric_batch,
    apply_window_photometric,
    jpeg_quality,
)
from spacepose.data.cache import CachedTriplets
from spacepose.data.jpeg import jpeg_round_trip
from spacepose.data.samples import TripletDataset

# Only the window ops: the tone curve, blur, noise and geometry off.
OLD_OFF = dict(gamma=0.0, contrast=0.0, brightness=0.0, noise_std=0.0, blur_prob=0.0)
OPS = {
    "style": dict(style_prob=1.0),
    "color_cast": dict(color_cast=0.3),
    "flare": dict(flare_prob=1.0),
    "vignetting": dict(vignetting=0.8),
    "frame_jitter": dict(frame_jitter=0.3),
    "exposure": dict(exposure_prob=1.0),
    "erase": dict(erase_prob=1.0),
    "grayscale": dict(grayscale_prob=1.0),
    "randconv": dict(randconv_prob=1.0),
}
ALL_ON = dict(style_prob=0.5, color_cast=0.2, flare_prob=0.5, vignetting=0.5, frame_jitter=0.1, erase_prob=0.5,
              grayscale_prob=0.3, chroma_blur_prob=0.5, jpeg_prob=0.5, exposure_prob=0.5, randconv_prob=0.5)


def windows(batch: int = 8, frames: int = 3, size: int = 32, seed: int = 0, repeated: bool = True) -> torch.Tensor:
    """(B, F, 3, H, W) in [0.1, 0.9]: a smooth spacecraft-like blob plus texture; with
    ``repeated`` every frame of a window is the same image."""
    g = torch.Generator().manual_seed(seed)
    y, x = torch.meshgrid(torch.linspace(-1, 1, size), torch.linspace(-1, 1, size), indexing="ij")
    blob = torch.exp(-2.0 * (x**2 + y**2))
    texture = torch.rand((batch, 1 if repeated else frames, 3, size, size), generator=g)
    images = 0.1 + 0.8 * (0.7 * blob + 0.3 * texture)
    return images.expand(batch, frames, 3, size, size).contiguous()


def test_defaults_leave_images_unchanged_and_draw_nothing():
    images = windows()
    same = torch.zeros(8, 3, dtype=torch.bool)
    generator = torch.Generator().manual_seed(3)
    state = generator.get_state()
    assert apply_window_photometric(images, same, AugmentConfig(), generator) is images
    assert torch.equal(generator.get_state(), state)
    # The batch path: the window ops add no draw, so the old chain's output is unchanged.
    a, b = torch.Generator().manual_seed(4), torch.Generator().manual_seed(4)
    old = apply_photometric_batch(images, same, AugmentConfig(), a)
    explicit_zero = AugmentConfig(style_prob=0.0, color_cast=0.0, flare_prob=0.0, vignetting=0.0, erase_prob=0.0,
                                  jpeg_prob=0.0, jpeg_quality_min=5)
    assert torch.equal(apply_photometric_batch(images, same, explicit_zero, b), old)
    assert torch.equal(a.get_state(), b.get_state())
    # The per-sample path: the same crops and the same numpy generator state with or without cfg.
    crop = (np.arange(32 * 32 * 3) % 251).astype(np.uint8).reshape(32, 32, 3)
    r1, r2 = np.random.default_rng(5), np.random.default_rng(5)
    with_cfg = apply_photometric([crop, crop.copy()], Photometric(noise_std=0.02), r1, AugmentConfig())
    without = apply_photometric([crop, crop.copy()], Photometric(noise_std=0.02), r2)
    assert all(np.array_equal(p, q) for p, q in zip(with_cfg, without))
    assert r1.bit_generator.state == r2.bit_generator.state


@pytest.mark.parametrize("name", list(OPS))
def test_each_op_changes_images_and_stays_in_range(name):
    images = windows()
    same = torch.zeros(8, 3, dtype=torch.bool)
    generator = torch.Generator().manual_seed(1)
    out = apply_window_photometric(images, same, AugmentConfig(**OPS[name]), generator)
    assert out.shape == images.shape and out.dtype == images.dtype
    assert out.min() >= 0.0 and out.max() <= 1.0
    changed = (out - images).abs().amax(dim=(1, 2, 3, 4)) > 1e-3
    assert changed.all(), name  # probability 1 (or a range): every window changes
    assert torch.equal(images, windows())  # the input is not written


@pytest.mark.parametrize("name", [n for n in OPS if n != "frame_jitter"] + ["all"])
def test_one_draw_per_window_keeps_identical_frames_identical(name):
    images = windows(batch=16)
    same = torch.zeros(16, 3, dtype=torch.bool)
    cfg = AugmentConfig(**(OPS[name] if name != "all" else {**ALL_ON, "frame_jitter": 0.0}))
    out = apply_window_photometric(images, same, cfg, torch.Generator().manual_seed(2))
    assert torch.equal(out[:, 0], out[:, 1]) and torch.equal(out[:, 1], out[:, 2])
    assert not torch.equal(out[0], out[1])  # ...but windows differ from each other


def test_frame_jitter_is_per_frame_but_keeps_target_copies():
    images = windows(batch=16)
    same = torch.tensor([[True, True, False]] * 16)  # frame 0 is the target (clamped edge)
    for cfg in (AugmentConfig(frame_jitter=0.3), AugmentConfig(**ALL_ON)):
        out = apply_window_photometric(images, same, cfg, torch.Generator().manual_seed(3))
        assert torch.equal(out[:, 0], out[:, 1])
        assert not torch.equal(out[:, 2], out[:, 1])  # the same picture, but another frame
    # Through the batch path too, with sensor noise (shared with the target as before).
    cfg = AugmentConfig(noise_std=0.05, blur_prob=1.0, **ALL_ON)
    out = apply_photometric_batch(images, same, cfg, torch.Generator().manual_seed(4))
    assert torch.equal(out[:, 0], out[:, 1]) and out.min() >= 0 and out.max() <= 1


def test_erasing_hits_the_same_rectangle_in_every_frame():
    images = windows(batch=32, repeated=False)  # every frame differs
    same = torch.zeros(32, 3, dtype=torch.bool)
    cfg = AugmentConfig(erase_prob=1.0, erase_max_area=0.25)
    out = apply_window_photometric(images, same, cfg, torch.Generator().manual_seed(5))
    changed = (out != images).any(dim=2)  # (B, F, H, W)
    for b in range(32):
        mask = changed[b, 0]
        rows, cols = torch.nonzero(mask.any(dim=1)).squeeze(1), torch.nonzero(mask.any(dim=0)).squeeze(1)
        box = torch.zeros_like(mask)
        box[rows.min() : rows.max() + 1, cols.min() : cols.max() + 1] = True
        # The noise may equal a pixel by chance: the changed pixels fill their box to ~100 %.
        assert (mask & ~box).sum() == 0 and (mask & box).sum() >= 0.99 * box.sum()
        for f in range(3):
            inside = box[None].expand(3, -1, -1)
            assert torch.equal(out[b, f][inside], out[b, 0][inside])  # the same fill
            assert torch.equal(out[b, f][~inside], images[b, f][~inside])  # the rest untouched
        share = float(box.sum()) / box.numel()
        assert 0.015 <= share <= 0.3, share
        aspect = (rows.max() - rows.min() + 1) / (cols.max() - cols.min() + 1)
        assert 1 / 3.5 <= float(aspect) <= 3.5
    none = apply_window_photometric(images, same, AugmentConfig(erase_prob=1e-9), torch.Generator().manual_seed(5))
    assert torch.equal(none, images)


def test_exposure_is_a_gain_in_stops_that_saturates():
    grey = torch.full((400, 1, 3, 8, 8), 0.4)
    grey[:, :, :, 0, 0] = 0.9  # a highlight
    same = torch.zeros(400, 1, dtype=torch.bool)
    out = apply_window_photometric(grey, same, AugmentConfig(exposure_prob=1.0, exposure_stops=2.0),
                                   torch.Generator().manual_seed(7))
    gain = out[:, 0, 0, 4, 4] / 0.4
    stops = torch.log2(gain)
    assert stops.min() >= -2.0 - 1e-5 and stops.max() <= 2.0 + 1e-5
    assert (stops < -1.0).float().mean() > 0.15 and (stops > 1.0).float().mean() > 0.15  # both ways, alike
    assert abs(float(stops.median())) < 0.3
    over = stops > 0.2
    assert torch.all(out[over, 0, :, 0, 0] == 1.0)  # 0.9 x more than 2**0.2 saturates
    assert torch.allclose(out[:, 0, 0, 0, 0][~over & (stops < 0)], 0.9 * gain[~over & (stops < 0)], atol=1e-5)
    half = apply_window_photometric(grey, same, AugmentConfig(exposure_prob=0.5), torch.Generator().manual_seed(7))
    untouched = (half == grey).all(dim=(1, 2, 3, 4)).float().mean()
    assert 0.4 < float(untouched) < 0.6


def test_flare_tint_is_warm_and_vignetting_darkens_corners():
    black = torch.zeros(16, 1, 3, 32, 32)
    same = torch.zeros(16, 1, dtype=torch.bool)
    flare = apply_window_photometric(black, same, AugmentConfig(flare_prob=1.0, flare_strength=1.0), torch.Generator())
    red, blue = flare[:, :, 0].sum(dim=(1, 2, 3)), flare[:, :, 2].sum(dim=(1, 2, 3))
    assert (red >= blue).all() and (flare.amax(dim=(1, 2, 3, 4)) >= 0.3 * 0.9).all()
    grey = torch.full((16, 1, 3, 32, 32), 0.5)
    dark = apply_window_photometric(grey, same, AugmentConfig(vignetting=0.9), torch.Generator())
    assert (dark <= 0.5 + 1e-6).all() and dark.min() >= 0.5 * (1 - 0.9) - 1e-6
    assert dark[..., 0, 0].mean() < dark[..., 14:18, 14:18].mean()


LUMA = torch.tensor([0.299, 0.587, 0.114]).view(1, 1, 3, 1, 1)


def test_grayscale_is_the_luma_in_every_channel():
    images = windows(repeated=False)
    same = torch.zeros(8, 3, dtype=torch.bool)
    out = apply_window_photometric(images, same, AugmentConfig(grayscale_prob=1.0), torch.Generator().manual_seed(6))
    assert torch.equal(out[:, :, 0], out[:, :, 1]) and torch.equal(out[:, :, 1], out[:, :, 2])
    assert torch.allclose(out[:, :, :1], (images * LUMA).sum(dim=2, keepdim=True), atol=1e-6)


def test_chroma_blur_keeps_the_luma_and_smooths_the_colour():
    images = windows(batch=16, repeated=False)  # in [0.1, 0.9]: no blurred colour leaves the cube
    same = torch.zeros(16, 3, dtype=torch.bool)
    cfg = AugmentConfig(chroma_blur_prob=1.0, chroma_blur_sigma=4.0)
    out = apply_window_photometric(images, same, cfg, torch.Generator().manual_seed(7))
    assert torch.allclose((out * LUMA).sum(dim=2), (images * LUMA).sum(dim=2), atol=1e-5)

    def roughness(x: torch.Tensor) -> torch.Tensor:  # per window: mean |horizontal step| of the chroma
        chroma = x - (x * LUMA).sum(dim=2, keepdim=True)
        return (chroma[..., 1:] - chroma[..., :-1]).abs().mean(dim=(1, 2, 3, 4))

    blurred = (out - images).abs().amax(dim=(1, 2, 3, 4)) > 1e-4  # sigma below 0.1 px: left as it is
    assert blurred.sum() >= 12 and (roughness(out)[blurred] < 0.7 * roughness(images)[blurred]).all()
    grey = images.mean(dim=2, keepdim=True).expand_as(images).contiguous()  # no colour: nothing to blur
    assert torch.allclose(apply_window_photometric(grey, same, cfg, torch.Generator().manual_seed(7)), grey, atol=1e-6)


def test_the_colour_ops_draw_last():
    images = windows(repeated=False)
    same = torch.zeros(8, 3, dtype=torch.bool)
    before = AugmentConfig(style_prob=1.0, erase_prob=1.0)
    never = AugmentConfig(style_prob=1.0, erase_prob=1.0, grayscale_prob=1e-12, chroma_blur_prob=1e-12)
    a = apply_window_photometric(images, same, before, torch.Generator().manual_seed(8))
    b = apply_window_photometric(images, same, never, torch.Generator().manual_seed(8))
    assert torch.equal(a, b)


def test_the_random_convolution_draws_last_and_keeps_each_windows_statistics():
    images = windows(repeated=False)
    same = torch.zeros(8, 3, dtype=torch.bool)
    before = AugmentConfig(style_prob=1.0, erase_prob=1.0, grayscale_prob=0.5)
    never = AugmentConfig(style_prob=1.0, erase_prob=1.0, grayscale_prob=0.5, randconv_prob=1e-12)
    a = apply_window_photometric(images, same, before, torch.Generator().manual_seed(8))
    assert torch.equal(apply_window_photometric(images, same, never, torch.Generator().manual_seed(8)), a)
    # Every window picked: its filtered part has the window's own mean and spread per channel, so
    # the blend keeps the mean (up to the clamp, which a [0.1, 0.9] window rarely meets).
    out = apply_window_photometric(images, same, AugmentConfig(randconv_prob=1.0), torch.Generator().manual_seed(9))
    dims = (1, 3, 4)
    assert torch.allclose(out.mean(dim=dims), images.mean(dim=dims), atol=0.03)
    assert not torch.allclose(out, images, atol=1e-3)


def test_the_random_convolution_moves_no_edge_of_a_flat_shape():
    # A bright square on black: whatever filter is drawn, the outside far from the square stays one
    # flat value and the inside far from its border another: texture changes, the outline does not move.
    images = torch.zeros((6, 3, 3, 40, 40))
    images[..., 10:30, 10:30] = torch.tensor([0.8, 0.5, 0.3]).view(3, 1, 1)
    out = apply_window_photometric(images, torch.zeros(6, 3, dtype=torch.bool), AugmentConfig(randconv_prob=1.0),
                                   torch.Generator().manual_seed(10))
    inner, corner = out[..., 14:26, 14:26], out[..., :5, :5]
    assert torch.allclose(inner, inner[..., :1, :1].expand_as(inner), atol=1e-5)
    assert torch.allclose(corner, corner[..., :1, :1].expand_as(corner), atol=1e-5)


def per_channel_gain(crops: np.ndarray, clean: np.ndarray) -> np.ndarray:
    """Mean per-channel gain of each crop over the bright pixels of ``clean``."""
    bright = clean.mean(axis=-3, keepdims=True) > 60
    bright = np.broadcast_to(bright, clean.shape)
    return np.stack([(crops[..., c, :, :][bright[..., c, :, :]].sum() / clean[..., c, :, :][bright[..., c, :, :]].sum())
                     for c in range(3)])


def test_per_sample_and_batch_paths_share_the_law(tmp_path):
    dataset = make_dataset(tmp_path)
    geometry_off = dict(scale=0.0, shift=0.0, rotation_deg=0.0)
    plain = TripletDataset(dataset, "train", small_config(**OLD_OFF, **geometry_off), train=True)
    cast = small_config(**OLD_OFF, **geometry_off, color_cast=0.3)
    everything = small_config(**OLD_OFF, **geometry_off, **ALL_ON)
    indices = [0, 3, 11, 12, 20]  # 0, 11, 12, 20: clamped edges, a frame repeated
    for cfg in (cast, everything):
        samples = TripletDataset(dataset, "train", cfg, train=True)
        batch = CachedTriplets.build(samples).batch(torch.tensor(indices), torch.Generator().manual_seed(0))
        for row, index in enumerate(indices):
            clean = plain.sample(index, np.random.default_rng(index))
            one = samples.sample(index, np.random.default_rng(index))
            for images in (one["images"], batch["images"][row]):
                assert images.dtype == torch.uint8 and images.shape == clean["images"].shape
                assert not torch.equal(images, clean["images"])
                triplet = samples.triplets[index]
                for a in range(3):
                    for b in range(3):
                        if triplet.frames[a] == triplet.frames[b]:
                            assert torch.equal(images[a], images[b]), (index, a, b)
                if cfg is cast:  # each channel's gain within [0.7, 1.3], one gain per window
                    gains = per_channel_gain(images.numpy().astype(float), clean["images"].numpy().astype(float))
                    assert np.all((gains > 0.69) & (gains < 1.31)), gains
            # Heatmap targets are those of the clean sample (photometry moves no keypoint).
            assert torch.equal(one["heatmaps"], clean["heatmaps"])
            assert torch.allclose(batch["heatmaps"][row], clean["heatmaps"], atol=1e-5)


@pytest.mark.parametrize("key, value, interval", [
    ("color_cast", 1.0, "[0, 1)"), ("color_cast", -0.1, "[0, 1)"),
    ("erase_prob", 1.5, "[0, 1]"), ("erase_prob", ".nan", "[0, 1]"),
    ("erase_max_area", 0.02, "(0.02, 1]"), ("erase_max_area", 1.2, "(0.02, 1]"),
    ("flare_prob", -0.5, "[0, 1]"), ("flare_strength", 2.5, "[0, 2]"),
    ("vignetting", 1.0, "[0, 1)"), ("style_prob", 2.0, "[0, 1]"),
    ("frame_jitter", 1.0, "[0, 1)"), ("jpeg_prob", 1.2, "[0, 1]"),
    ("jpeg_quality_min", 4, "[5, 95]"), ("jpeg_quality_min", 96, "[5, 95]"),
    ("grayscale_prob", 1.5, "[0, 1]"), ("chroma_blur_prob", -0.1, "[0, 1]"), ("chroma_blur_sigma", 9, "[0, 8]"),
    ("exposure_prob", 1.1, "[0, 1]"), ("exposure_stops", 0, "(0, 4]"), ("exposure_stops", 4.5, "(0, 4]"),
    ("randconv_prob", 1.5, "[0, 1]"),
])
def test_config_refuses_values_out_of_range(key, value, interval):
    with pytest.raises(ConfigError, match=rf"data\.augment\.{key} = .*; expected .* in {re.escape(interval)}$"):
        load_config("cpu", [f"data.augment.{key}={value}"])


def test_config_accepts_the_ranges_and_refuses_wrong_types():
    edges = ["color_cast=0.99", "erase_prob=1", "erase_max_area=1", "flare_prob=0", "flare_strength=2",
             "vignetting=0", "style_prob=1", "frame_jitter=0.5"]
    cfg = load_config("cpu", [f"data.augment.{edge}" for edge in edges])
    assert cfg.data.augment.erase_prob == 1.0 and isinstance(cfg.data.augment.erase_prob, float)
    for value in ("often", "true", "[0.1, 0.2]"):
        with pytest.raises(ConfigError, match=r"data\.augment\.erase_prob: expected a number"):
            load_config("cpu", [f"data.augment.erase_prob={value}"])


# ------------------------------------------------------------------------------- compression


def test_jpeg_quality_spans_its_range():
    cfg = AugmentConfig(jpeg_quality_min=30)
    assert jpeg_quality(0.0, cfg) == 30 and jpeg_quality(0.999999, cfg) == 95
    drawn = {jpeg_quality(u, cfg) for u in np.linspace(0.0, 0.999999, 2000)}
    assert drawn == set(range(30, 96))  # every integer quality, none outside
    assert jpeg_quality(0.7, AugmentConfig(jpeg_quality_min=95)) == 95


def test_jpeg_round_trip_costs_more_at_lower_quality():
    crop = (windows(batch=1, size=64)[0, 0].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    errors = [np.abs(jpeg_round_trip(crop, q).astype(float) - crop).mean() for q in (10, 50, 95)]
    assert errors[0] > errors[1] > errors[2] > 0


def test_batch_compression_is_the_codec_at_the_window_quality():
    images = windows(batch=6, size=32, repeated=False)
    images[:, 2] = images[:, 1]  # a repeated frame
    same = torch.zeros(6, 3, dtype=torch.bool)
    no_tone = dict(gamma=0.0, contrast=0.0, brightness=0.0, noise_std=0.0, blur_prob=0.0)
    cfg = AugmentConfig(**no_tone, jpeg_prob=1.0, jpeg_quality_min=20)
    out = apply_photometric_batch(images, same, cfg, torch.Generator().manual_seed(7))
    # The same draws again: the tone curve draws its 6 numbers per window first, then the step its 2.
    generator = torch.Generator().manual_seed(7)
    for _ in range(6):
        torch.rand((6,), generator=generator, dtype=torch.float64)
    torch.randn(images.shape, generator=generator, dtype=images.dtype)
    draws = torch.rand((6, 2), generator=generator, dtype=torch.float64)
    for row in range(6):
        quality = jpeg_quality(float(draws[row, 1]), cfg)
        assert 20 <= quality <= 95
        for frame in range(3):
            rgb = (images[row, frame].permute(1, 2, 0).numpy() * 255.0).round().astype(np.uint8)
            expected = jpeg_round_trip(np.ascontiguousarray(rgb[..., ::-1]), quality)[..., ::-1] / 255.0
            got = out[row, frame].permute(1, 2, 0).numpy()
            assert np.allclose(got, expected, atol=1e-6), (row, frame)
    assert torch.equal(out[:, 1], out[:, 2])  # identical frames stay identical
    assert not torch.equal(out, images)


def test_compression_leaves_the_windows_it_does_not_pick():
    images = windows(batch=32, size=32)
    same = torch.zeros(32, 3, dtype=torch.bool)
    no_tone = dict(gamma=0.0, contrast=0.0, brightness=0.0, noise_std=0.0, blur_prob=0.0)
    plain = apply_photometric_batch(images, same, AugmentConfig(**no_tone), torch.Generator().manual_seed(1))
    half = apply_photometric_batch(images, same, AugmentConfig(**no_tone, jpeg_prob=0.5), torch.Generator().manual_seed(1))
    changed = (half - plain).abs().amax(dim=(1, 2, 3, 4)) > 1e-6
    assert 0 < int(changed.sum()) < 32  # about half the windows, the rest exactly as without the step
    assert torch.equal(half[~changed], plain[~changed])
