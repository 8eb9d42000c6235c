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

