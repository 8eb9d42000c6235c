"""Same results before and after a refactoring: a fixed checkpoint and dataset give the recorded
predictions and training outcome (tests/regression/make_expected.py wrote them).

Not bit for bit: the last bits depend on the CPU beyond its torch build and instruction set (two
AMD EPYC machines with the same torch and AVX512 kernels differ by ~1e-6 px), so the keypoints and
the crop boxes made from them must agree to 1e-3 px, the poses to 1e-5, absolute or relative, and
the training's validation metrics to 1e-6 relative; the training's weights are not compared (their
fingerprint is a hash of every bit).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "regression"))

import make_expected  # noqa: E402
from test_evaluate import write_dataset  # noqa: E402

EXPECTED = np.load(make_expected.EXPECTED)


@pytest.fixture(scope="module")
def data_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("regression") / "data",
                         {"train": ["RT000"], "test": ["RT001", "RT002"]}, frames=8)


def _assert_same(name: str, got: np.ndarray, expected: np.ndarray) -> None:
    if got.dtype == bool:
        np.testing.assert_array_equal(got, expected, err_msg=name)
    else:
        pixels = "keypoints" in name or "boxes" in name  # pixel quantities; the rest are poses
        # Poses to 1e-5 absolute or relative (a translation of 9 m rounds at ~1e-6 of it).
        np.testing.assert_allclose(got, expected, rtol=0 if pixels else 1e-5, atol=1e-3 if pixels else 1e-5,
                                   err_msg=name)


@pytest.mark.parametrize("case", list(make_expected.CASES))
def test_predictions_are_the_recorded_ones(case: str, data_root: Path) -> None:
    got = make_expected.as_arrays(make_expected.predictions_for(data_root, *make_expected.CASES[case]), case)
    assert set(got) == {k for k in EXPECTED.files if k.startswith(case + "/")}
    for key, value in got.items():
        _assert_same(key, value, EXPECTED[key])


def test_training_steps_and_validation_are_the_recorded_ones(data_root: Path, tmp_path: Path) -> None:
    got = make_expected.training_outcome(data_root, tmp_path / "run")
    assert list(got["train/metric_names"]) == list(EXPECTED["train/metric_names"])
    np.testing.assert_allclose(got["train/metric_values"], EXPECTED["train/metric_values"], rtol=1e-6, equal_nan=True)
