"""Crop jitter laws (spacepose.data.jitter): mmpose 0.x's clipped normals as ViTPose draws them, the
uniform law unchanged, the per-sample and batched forms alike, and the presets' choices."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import stats

from spacepose.config import AugmentConfig, ConfigError, load_config
from spacepose.data import jitter
from spacepose.data.augment import sample_crop_jitter, sample_crop_jitter_batch

VITPOSE = AugmentConfig(scale=0.5, rotation_deg=40.0, shift=0.0, jitter_law="mmpose", rotation_prob=0.6)


def mmpose_reference(rng: np.random.Generator, sf: float, rf: float, rot_prob: float) -> tuple[float, float]:
    """mmpose 0.x TopDownGetRandomScaleRotation.__call__, line by line, with ``rng`` for np.random."""
    s_factor = np.clip(rng.standard_normal() * sf + 1, 1 - sf, 1 + sf)
    r_factor = np.clip(rng.standard_normal() * rf, -rf * 2, rf * 2)
    r = r_factor if rng.random() <= rot_prob else 0
    return float(s_factor), float(r)


def draws(cfg: AugmentConfig, count: int = 40000, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    samples = [jitter.sample_crop_jitter_for(rng, cfg) for _ in range(count)]
    return (np.array([s.scale for s in samples]), np.array([s.shift for s in samples]),
            np.array([s.rotation_deg for s in samples]))


def batch_draws(cfg: AugmentConfig, count: int = 40000, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    scale, shift, rotation = jitter.sample_crop_jitter_batch_for(count, cfg, torch.Generator().manual_seed(seed))
    assert scale.dtype == shift.dtype == rotation.dtype == torch.float64
    assert scale.shape == (count,) and shift.shape == (count, 2) and rotation.shape == (count,)
    return scale.numpy(), shift.numpy(), rotation.numpy()


def test_mmpose_law_is_mmposes_code_draw_for_draw():
    rng, reference = np.random.default_rng(3), np.random.default_rng(3)
    for _ in range(2000):
        got = jitter.sample_crop_jitter_mmpose(rng, VITPOSE)
        assert (got.scale, got.rotation_deg) == mmpose_reference(reference, 0.5, 40.0, 0.6)
        assert got.shift == (0.0, 0.0)  # ViTPose's COCO pipeline shifts no centre


@pytest.mark.parametrize("path", ["per-sample", "batched"])
def test_mmpose_law_shape(path):
    """A normal draw with sigma rf clipped to +-2 rf, on 60 % of the crops; scale normal, sigma sf,
    clipped to [1 - sf, 1 + sf] (so 15.9 % of the draws sit on each bound)."""
    scale, shift, rotation = (draws if path == "per-sample" else batch_draws)(VITPOSE)
    assert np.all(np.abs(scale - 1.0) <= 0.5) and np.all(np.abs(rotation) <= 80.0)
    assert np.mean(rotation == 0.0) == pytest.approx(0.4, abs=0.01)
    rotated = rotation[rotation != 0.0]
    assert np.mean(np.abs(rotated) == 80.0) == pytest.approx(2 * stats.norm.sf(2.0), abs=0.005)
    inner = rotated[np.abs(rotated) < 80.0]
    assert stats.kstest(inner / 40.0, stats.truncnorm(-2.0, 2.0).cdf).pvalue > 1e-3
    for bound in (0.5, 1.5):
        assert np.mean(scale == bound) == pytest.approx(stats.norm.sf(1.0), abs=0.01)
    assert np.mean(np.abs(rotation) > 40.0) > 0.05  # beyond the uniform law's +-40 deg
    assert np.all(shift == 0.0)


def test_batched_and_per_sample_mmpose_laws_agree():
    cfg = AugmentConfig(scale=0.3, rotation_deg=25.0, shift=0.1, jitter_law="mmpose", rotation_prob=0.6)
    one, batch = draws(cfg, 30000), batch_draws(cfg, 30000)
    for a, b in zip(one, batch):
        assert stats.ks_2samp(a.ravel(), b.ravel()).pvalue > 1e-3
    shifted = np.any(one[1] != 0.0, axis=1)
    assert np.mean(shifted) == pytest.approx(jitter.MMPOSE_SHIFT_PROB, abs=0.01)
    assert np.all(np.abs(one[1]) <= 0.1) and np.all(np.abs(batch[1]) <= 0.1)


def test_uniform_law_draws_exactly_what_augment_draws():
    cfg = AugmentConfig(scale=0.5, rotation_deg=40.0, shift=0.16)
    assert (cfg.jitter_law, cfg.rotation_prob) == ("uniform", 1.0)
    rng, reference = np.random.default_rng(5), np.random.default_rng(5)
    for _ in range(200):
        assert jitter.sample_crop_jitter_for(rng, cfg) == sample_crop_jitter(reference, cfg)
    ours = jitter.sample_crop_jitter_batch_for(64, cfg, torch.Generator().manual_seed(2))
    theirs = sample_crop_jitter_batch(64, cfg, torch.Generator().manual_seed(2))
    for a, b in zip(ours, theirs):
        assert torch.equal(a, b)


@pytest.mark.parametrize("path", ["per-sample", "batched"])
def test_uniform_law_with_a_rotation_probability(path):
    cfg = AugmentConfig(scale=0.2, rotation_deg=30.0, shift=0.05, rotation_prob=0.25)
    scale, _, rotation = (draws if path == "per-sample" else batch_draws)(cfg, 20000)
    assert np.mean(rotation != 0.0) == pytest.approx(0.25, abs=0.01)
    assert np.all(np.abs(rotation) <= 30.0) and np.all(np.abs(scale - 1.0) <= 0.2)
    assert stats.kstest(rotation[rotation != 0.0], stats.uniform(-30.0, 60.0).cdf).pvalue > 1e-3


def test_presets_and_checks():
    paper = load_config("paper").data.augment
    assert (paper.jitter_law, paper.rotation_prob, paper.scale, paper.rotation_deg, paper.shift) == (
        "mmpose", 0.6, 0.5, 40.0, 0.0)
    plus = load_config("paper-plus").data.augment
    assert (plus.jitter_law, plus.rotation_prob, plus.scale, plus.rotation_deg, plus.shift) == (
        "uniform", 1.0, 0.5, 40.0, 0.16)
    cpu = load_config("cpu").data.augment
    assert (cpu.jitter_law, cpu.rotation_prob) == ("uniform", 1.0)
    with pytest.raises(ConfigError, match="data.augment.jitter_law: expected one of uniform, mmpose, got 'normal'"):
        load_config("paper", ["data.augment.jitter_law=normal"])
    with pytest.raises(ConfigError, match=r"data.augment.rotation_prob = 1.5; expected a probability in \[0, 1\]"):
        load_config("paper", ["data.augment.rotation_prob=1.5"])


def test_both_loaders_draw_the_configured_law(tmp_path, monkeypatch):
    """The per-sample loader and the cached one both go through this module, so a config's
    jitter_law reaches training."""
    from test_samples import make_dataset, small_config

    from spacepose.data.cache import CachedTriplets
    from spacepose.data.samples import TripletDataset

    calls = []
    per_sample, batched = jitter.sample_crop_jitter_mmpose, jitter.sample_crop_jitter_mmpose_batch
    monkeypatch.setattr(jitter, "sample_crop_jitter_mmpose", lambda *a: calls.append("sample") or per_sample(*a))
    monkeypatch.setattr(jitter, "sample_crop_jitter_mmpose_batch", lambda *a: calls.append("batch") or batched(*a))
    cfg = small_config(jitter_law="mmpose", rotation_prob=0.6)
    samples = TripletDataset(make_dataset(tmp_path), "train", cfg, train=True)
    samples.sample(0, np.random.default_rng(0))
    CachedTriplets.build(samples).batch(torch.arange(4), torch.Generator().manual_seed(0))
    assert calls == ["sample", "batch"]
