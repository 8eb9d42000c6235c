"""The demo's plan: it reuses a dataset only when it was generated with the same options."""

import dataclasses
import json

from spacepose.demo import DemoPlan, _same_generator_options
from spacepose.synthetic.writer import GeneratorOptions


def test_a_dataset_is_reused_only_for_the_same_plan(tmp_path):
    plan = DemoPlan()
    options = GeneratorOptions(sequences=plan.sequences, frames=plan.frames, width=plan.width, height=plan.height,
                               seed=plan.seed, splits=plan.splits, rotation_rate_deg_s=plan.rotation_rate_deg_s)
    path = tmp_path / "dataset.json"
    assert not _same_generator_options(path, options)
    recorded = json.loads(json.dumps(dataclasses.asdict(options)))
    path.write_text(json.dumps({"generator": {"options": recorded}}))
    assert _same_generator_options(path, options)
    assert not _same_generator_options(path, dataclasses.replace(options, seed=1))
    assert not _same_generator_options(path, dataclasses.replace(options, width=512))
    path.write_text("{not json")
    assert not _same_generator_options(path, options)



def test_the_plan_holds_out_the_same_sequence_counts_whatever_its_size():
    from spacepose.synthetic.writer import split_counts

    assert split_counts(2500, DemoPlan().splits) == [2340, 80, 80]
    assert split_counts(1000, DemoPlan(sequences=1000).splits) == [840, 80, 80]
    assert split_counts(100, DemoPlan(sequences=100).splits) == [84, 8, 8]
    assert split_counts(3, DemoPlan(sequences=3).splits) == [1, 1, 1]


def test_a_plan_without_room_for_three_splits_is_refused():
    import pytest

    from spacepose.config import ConfigError

    with pytest.raises(ConfigError, match="--sequences 2"):
        DemoPlan(sequences=2)
