"""The demo's plan: defined by work, reused data only for the same plan, the same metrics whatever
the thread count, and --minutes as an explicit cut."""

import argparse
import dataclasses
import json
import shutil

import pytest

from spacepose.config import ConfigError
from spacepose.pipeline.demo import (
    LOOP_OVERHEAD,
    REPRODUCIBILITY_TOLERANCE,
    DemoPlan,
    Stage,
    StageCost,
    _same_generator_options,
    demo_stages,
    fit_to_minutes,
    run_demo,
    stage_config,
)
from spacepose.synthetic.writer import GeneratorOptions, split_counts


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
    assert not _same_generator_options(path, dataclasses.replace(options, appearance="randomized"))
    path.write_text("{not json")
    assert not _same_generator_options(path, options)


def test_the_plan_holds_out_exact_sequence_counts():
    plan = DemoPlan()
    assert split_counts(plan.sequences, plan.splits) == [plan.sequences - 120, 40, 80]
    small = DemoPlan(sequences=5, val_sequences=1, test_sequences=2)
    assert split_counts(5, small.splits) == [2, 1, 2]
    with pytest.raises(ConfigError, match="--sequences 3"):
        DemoPlan(sequences=3, val_sequences=1, test_sequences=2)


def test_every_stage_is_defined_by_steps_and_seed_not_minutes(tmp_path):
    plan = DemoPlan(steps=123, seed=4)
    stages = demo_stages(plan, tmp_path)
    assert [s.folder for s in stages] == ["ma", "n-ma"]
    assert all(s.steps == 123 and s.init_from == plan.start for s in stages)
    for stage in stages:
        cfg = stage_config(plan, stage)
        assert cfg.train.steps == 123 and cfg.train.seed == 4 and cfg.train.max_minutes == 0
        assert cfg.model.motion_aware == (stage.folder == "ma")
        assert cfg.model.encoder.weights == plan.start and cfg.train.init_from is None  # the paper's protocol
        whole = stage_config(dataclasses.replace(plan, encoder_only=False), stage)
        assert whole.train.init_from == plan.start and whole.model.encoder.weights is None
        # The arms' rate: lr_ratio x the preset's (half by default: the built-in demo's numbers).
        preset_lr = stage_config(dataclasses.replace(plan, scratch_steps=1), Stage("s", "s", 1, False, None)).train.lr
        assert cfg.train.lr == pytest.approx(0.5 * preset_lr)
        assert stage_config(dataclasses.replace(plan, lr_ratio=1.0), stage).train.lr == pytest.approx(preset_lr)
    with pytest.raises(ConfigError, match="--lr-ratio"):
        DemoPlan(lr_ratio=0.0)
    scratch = demo_stages(dataclasses.replace(plan, scratch_steps=50), tmp_path)
    assert scratch[0].folder == "single-frame" and scratch[0].init_from is None and scratch[0].steps == 50
    assert scratch[1].init_from == str(tmp_path / "single-frame" / "best.pt")


def test_every_evaluation_of_the_arms_averages_the_plans_quarter_turns(tmp_path):
    plan = DemoPlan()
    for stage in demo_stages(plan, tmp_path):
        assert stage_config(plan, stage).eval.test_rotations == plan.test_rotations == 2
        assert stage_config(dataclasses.replace(plan, test_rotations=4), stage).eval.test_rotations == 4
    with pytest.raises(ConfigError, match="--test-rotations 3"):
        DemoPlan(test_rotations=3)


def test_the_crop_size_is_the_arms_input_size_and_the_start_loads_into_it(tmp_path):
    from spacepose.models import build_model

    plan = DemoPlan(crop_size=80)
    stage = demo_stages(plan, tmp_path)[0]
    cfg = stage_config(plan, stage)
    assert tuple(cfg.data.input_size) == (80, 80)
    assert tuple(stage_config(DemoPlan(), stage).data.input_size) == (64, 64)  # the preset's
    model = build_model(cfg)  # the 64-px start's encoder, its position embedding resampled to 10 x 10
    assert model.encoder.vit.pos_embed.shape[1] == 100
    for bad in (70, 24, 512):
        with pytest.raises(ConfigError, match=f"--crop-size {bad}"):
            DemoPlan(crop_size=bad)


def test_a_plan_on_80_px_crops_starts_from_the_entry_trained_at_that_size(monkeypatch, tmp_path):
    from spacepose.cli import demo as demo_cli
    from spacepose.models import build_model
    from spacepose.pipeline import demo

    plans = []
    monkeypatch.setattr(demo, "run_demo", lambda out, plan, progress, minutes: plans.append(plan))
    parser = argparse.ArgumentParser()
    demo_cli.add_arguments(parser)
    for argv in (["--crop-size", "80"], [], ["--crop-size", "72"], ["--crop-size", "80", "--start", "zoo:cpu-single-frame"]):
        demo_cli.run(parser.parse_args(argv))
    assert [p.start for p in plans] == [demo.CROP_80_START, demo.ZOO_START, demo.ZOO_START, "zoo:cpu-single-frame"]
    assert (demo.default_start(True, 80), demo.default_start(True, None)) == (demo.CROP_80_START, demo.MESH_START)
    model = build_model(stage_config(plans[0], demo_stages(plans[0], tmp_path)[0]))
    report = model.encoder.load_report
    assert "pos_embed" in report.matched and not any("resampled pos_embed" in note for note in report.notes)  # its own grid


def test_minutes_cut_steps_down_never_up_and_say_so():
    plan = DemoPlan(steps=1000)
    costs = [StageCost(Stage("MA", "ma", 1000, True, "x"), 0.3 / LOOP_OVERHEAD, 0.01),
             StageCost(Stage("N-MA", "n-ma", 1000, False, "x"), 0.1 / LOOP_OVERHEAD, 0.01)]
    same, cut = fit_to_minutes(plan, costs, minutes=60, elapsed=1, reserve=1)
    assert same == plan and cut == ""
    scaled, cut = fit_to_minutes(plan, costs, minutes=5.0, elapsed=1.0, reserve=1.0)  # 3 min of the 6.7 needed
    assert scaled.steps == 450 and "1000 -> 450" in cut
    with pytest.raises(ConfigError, match="--minutes 1"):
        fit_to_minutes(plan, costs, minutes=1.0, elapsed=0.5, reserve=0.5)


@pytest.mark.slow
def test_a_reduced_plan_gives_the_same_metrics_with_one_and_two_threads(tmp_path):
    plan = DemoPlan(sequences=6, frames=12, width=128, height=96, val_sequences=1, test_sequences=2, steps=4, seed=3,
                    long_sequences=2, long_frames=10)
    one = run_demo(tmp_path / "one", dataclasses.replace(plan, threads=1), progress=False)
    (tmp_path / "two").mkdir()
    shutil.copytree(tmp_path / "one" / "data", tmp_path / "two" / "data")  # the generator's bytes are seeded
    two = run_demo(tmp_path / "two", dataclasses.replace(plan, threads=2), progress=False)
    for arm in ("MA", "N-MA"):
        assert one["stages"][arm.lower()]["steps"] == two["stages"][arm.lower()]["steps"] == 4
        for key, tolerance in REPRODUCIBILITY_TOLERANCE.items():
            assert abs(one["results"][arm][key] - two["results"][arm][key]) <= tolerance, (arm, key)
    comparison = (tmp_path / "one" / "comparison.md").read_text()
    assert comparison.count("optimiser steps") == 2
    assert set(one["shifted"]) == set(plan.shifted_looks) == {"polygons", "camera"}
    assert "MA (polygons)" in comparison and "N-MA (camera)" in comparison
    for look in plan.shifted_looks:  # the same scenes, another look: the labels are the data's own
        assert (tmp_path / "one" / f"data-{look}" / "test.csv").read_bytes() == (tmp_path / "one" / "data" / "test.csv").read_bytes()
    assert "MA + tracking (smoothed)" in (tmp_path / "one" / "comparison.md").read_text()
    assert set(one["tracking"]) == {"per-frame", "tracked (online)", "tracked (smoothed)"}
    assert (tmp_path / "one" / "track-ma" / "poses.csv").exists()
    for report in ("eval-ma", "eval-n-ma", "eval-ma-camera"):  # the checkpoints carry the plan's turns
        assert json.loads((tmp_path / "one" / report / "metrics.json").read_text())["config"]["eval"]["test_rotations"] == 2
