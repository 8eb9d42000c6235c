"""Checkpoints hold plain data and load with weights_only=True: a crafted file cannot run code."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from spacepose.train import rng_state, set_rng_state
from spacepose.weights.checkpoint import (
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
    upgrade_checkpoint,
)


class _CreatesAFile:
    """Unpickling this creates ``path``: the kind of payload a hostile checkpoint carries."""

    def __init__(self, path: str):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_a_checkpoint_whose_unpickling_runs_code_is_refused_and_the_code_does_not_run(tmp_path):
    marker = tmp_path / "ran.txt"
    crafted = tmp_path / "crafted.pt"
    torch.save({"model": {}, "config": {}, "payload": _CreatesAFile(str(marker))}, crafted)
    assert not marker.exists()  # pickling does not run it; only unpickling would
    with pytest.raises(CheckpointError, match=f"{crafted}.*not opened"):
        load_checkpoint(crafted)
    assert not marker.exists()


def test_training_state_round_trips_as_plain_data(tmp_path):
    np.random.seed(3)
    state = {"model": {"w": torch.ones(2)}, "config": {"name": "x"}, "rng": rng_state(),
             "metrics": {"pck10": np.float64(0.5)}}
    save_checkpoint(tmp_path / "a.pt", state)
    loaded = load_checkpoint(tmp_path / "a.pt")
    assert loaded["metrics"]["pck10"] == 0.5 and type(loaded["metrics"]["pck10"]) is float
    expected = np.random.rand(4)
    set_rng_state(loaded["rng"])
    assert np.array_equal(np.random.rand(4), expected)


def test_an_old_checkpoint_is_refused_then_upgraded_once(tmp_path):
    old = tmp_path / "old.pt"
    np.random.seed(5)
    legacy_rng = {**rng_state(), "numpy": np.random.get_state()}  # what earlier versions pickled
    torch.save({"model": {"w": torch.zeros(1)}, "config": {"name": "x"}, "rng": legacy_rng}, old)
    with pytest.raises(CheckpointError, match="upgrade-checkpoint"):
        load_checkpoint(old)
    upgrade_checkpoint(old, tmp_path / "new.pt")
    state = load_checkpoint(tmp_path / "new.pt")
    expected = np.random.rand(3)
    set_rng_state(state["rng"])
    assert np.array_equal(np.random.rand(3), expected)


def test_pickle_payload_is_really_active():
    """The crafted object above does run code under a plain unpickler (so the refusal is meaningful)."""
    import os
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "x")
        pickle.loads(pickle.dumps(_CreatesAFile(path)))
        assert os.path.exists(path)
