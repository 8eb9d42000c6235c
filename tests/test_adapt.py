"""``spacepose adapt``: pseudo-labels from the track only, rounds that resume, the guard, and the
light test-time variant; bad input refused before any training."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from spacepose.cli import main
from spacepose.config import ConfigError
from spacepose.data import load_dataset
from spacepose.inference.track import track_split
from spacepose.models.loading import load_model
from spacepose.pipeline import adapt as adapt_module
from test_evaluate import save_tiny_checkpoint, tiny_config, write_dataset

torch.set_num_threads(1)
QUICK = ["train.batch_size=4", "train.micro_batch=4", "data.workers=0"]


@pytest.fixture(scope="module")
def setting(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    root = tmp_path_factory.mktemp("adapt")
    synthetic = write_dataset(root / "synthetic", {"train": ["RT000"], "val": ["RT001"]}, frames=5)
    footage = write_dataset(root / "footage", {"test": ["RT002", "RT003"]}, frames=6)
    cfg = tiny_config()
    cfg.track.sure_confidence = 0.0  # a random network: every frame counts as sure, so tracks exist
    return synthetic, footage, save_tiny_checkpoint(root / "tiny.pt", cfg)


def test_pseudo_labels_come_from_the_track_in_runs_of_consecutive_frames(setting) -> None:
    synthetic, footage, checkpoint = setting
    model, cfg = load_model(checkpoint)
    dataset = load_dataset(footage)
    run = track_split(model, cfg, dataset, "test", torch.device("cpu"), smooth=True, progress=False)
    q, t, kept = adapt_module.tracked_poses(run)
    sequences = adapt_module.pseudo_sequences(run, dataset, "test", 0.0)
    frames = [f for s in sequences for f in s.frames]
    assert len(frames) == int(kept.sum()) > 0
    for sequence in sequences:
        assert sequence.camera == dataset.camera
        assert np.all(np.diff([f.index for f in sequence.frames]) == 1)  # neighbours are neighbours in time
    row = {(s, f): i for i, (s, f) in enumerate(zip(run.predictions.filename, run.predictions.frame_number))}
    for frame in frames:  # the tracked pose, never the footage's own label
        i = row[(frame.filename, frame.index)]
        np.testing.assert_array_equal(frame.q, q[i])
        assert not np.allclose(frame.q, run.predictions.q_gt[i])


def test_rounds_are_recorded_resume_and_keep_a_loadable_model(setting, tmp_path, capsys) -> None:
    synthetic, footage, checkpoint = setting
    out = tmp_path / "adapt"
    argv = ["adapt", "--checkpoint", str(checkpoint), "--data", str(footage), "--split", "test", "--synthetic",
            str(synthetic), "--out", str(out), "--steps", "2", "--device", "cpu", "--no-progress"] + QUICK
    assert main(argv + ["--rounds", "1"]) == 0
    record = json.loads((out / "adapt.json").read_text())
    assert [r["round"] for r in record["rounds"]] == [0, 1]
    first = record["rounds"][1]
    assert first["trained_on_pseudo_labels"] > 0 and first["steps"] == 2 and "pseudo_label_error" in first
    assert record["rounds"][0]["pseudo_label_error"]["frames"] > 0  # the labels, compared, never trained on
    assert record["rounds"][0]["synthetic_val"]["frames"] == 5  # the synthetic val split, the second guard
    assert 0.0 <= first["synthetic_val"]["pck10"] <= 100.0
    assert record["visibility"].startswith("network confidence (")  # the fixture's synthetic set names no mesh
    best = out / "round-1" / "best.pt"
    stamp = best.stat().st_mtime_ns
    assert main(argv + ["--rounds", "2"]) == 0  # resumes: round 1 is not trained again
    assert best.stat().st_mtime_ns == stamp
    record = json.loads((out / "adapt.json").read_text())
    assert len(record["rounds"]) == 3 or record.get("stopped")
    load_model(out / "adapted.pt")
    printed = capsys.readouterr().out
    assert "round 1:" in printed and "pseudo-label visibility: network confidence (" in printed


def test_the_guard_keeps_the_previous_model_when_the_track_gets_worse() -> None:
    plan = adapt_module.AdaptPlan()
    before = {"supported_share": 0.9, "disagreement_deg": 10.0}
    assert adapt_module.round_is_better({"supported_share": 0.9, "disagreement_deg": 9.0}, before, plan)
    assert not adapt_module.round_is_better({"supported_share": 0.8, "disagreement_deg": 5.0}, before, plan)
    assert not adapt_module.round_is_better({"supported_share": 0.95, "disagreement_deg": 12.0}, before, plan)
    # More supported (harder) frames may raise the mean; over the frames both rounds keep it fell.
    more = {"supported_share": 0.99, "disagreement_deg": 12.0, "disagreement_common_deg": 8.0,
            "disagreement_common_before_deg": 10.0}
    assert adapt_module.round_is_better(more, before, plan)
    assert not adapt_module.round_is_better({**more, "disagreement_common_deg": 11.5}, before, plan)
    # One sequence fewer supported: kept when the common frames agree clearly better, not otherwise,
    # and never when more than supported_drop_max of the footage lost its support.
    fewer = {"supported_share": 0.875, "disagreement_deg": 8.0, "disagreement_common_before_deg": 10.0}
    assert adapt_module.round_is_better({**fewer, "disagreement_common_deg": 8.0}, before, plan)
    assert not adapt_module.round_is_better({**fewer, "disagreement_common_deg": 9.7}, before, plan)
    assert not adapt_module.round_is_better({**fewer, "supported_share": 0.8, "disagreement_common_deg": 2.0},
                                            before, plan)


def test_the_synthetic_guard_is_measured_against_the_model_before_adaptation() -> None:
    plan = adapt_module.AdaptPlan(synthetic_drop=0.5)
    start = {"pck10": 90.0}
    assert adapt_module.synthetic_holds({"pck10": 89.6}, start, plan)
    assert not adapt_module.synthetic_holds({"pck10": 89.4}, start, plan)
    assert adapt_module.synthetic_holds(None, None, plan)  # no val split: nothing to check against
    with pytest.raises(ConfigError, match="--synthetic-drop"):
        adapt_module.AdaptPlan(synthetic_drop=-1.0)


def test_the_footage_repeats_in_the_rounds_training_split(setting) -> None:
    synthetic = load_dataset(setting[0])
    pseudo = list(load_dataset(setting[1]).split("test"))
    joined = adapt_module.training_set(synthetic, pseudo, repeats=3)
    train = synthetic.split("train")
    assert joined.split("train")[:len(train)] == train and joined.split("train")[len(train):] == pseudo * 3
    assert joined.split("val") == synthetic.split("val")
    for bad in (0, 101):
        with pytest.raises(ConfigError, match="--footage-repeats"):
            adapt_module.AdaptPlan(footage_repeats=bad)


def test_a_round_trains_on_the_repeated_footage(setting, tmp_path) -> None:
    synthetic, footage, checkpoint = setting
    plan = adapt_module.AdaptPlan(rounds=1, steps=1, footage_repeats=2)
    record = adapt_module.adapt(checkpoint, load_dataset(footage), "test", load_dataset(synthetic), tmp_path / "a",
                                plan, overrides=QUICK, progress=False)
    assert record["rounds"][1]["footage_repeats"] == 2 and record["rounds"][1]["trained_on_pseudo_labels"] > 0


def test_the_help_states_the_plans_defaults(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["adapt", "--help"])
    shown = " ".join(capsys.readouterr().out.split())
    assert f"(default {adapt_module.AdaptPlan.synthetic_drop})" in shown
    assert f"(default {adapt_module.AdaptPlan.lr_ratio})" in shown
    assert f"(default {adapt_module.AdaptPlan.footage_repeats})" in shown


def test_the_rounds_fine_tune_at_the_plans_share_of_the_checkpoints_rate() -> None:
    cfg = tiny_config()
    cfg.train.lr, cfg.train.warm_start_lr_ratio = 1.0e-3, 0.5
    rates = [adapt_module.round_config(cfg, Path("start.pt"), adapt_module.AdaptPlan(lr_ratio=ratio), 1, []).train.lr
             for ratio in (1.0, 0.25)]
    assert rates == pytest.approx([5.0e-4, 1.25e-4])
    assert adapt_module.round_config(cfg, Path("s.pt"), adapt_module.AdaptPlan(), 1, ["train.lr=0.01"]).train.lr == 0.01
    with pytest.raises(ConfigError, match="--lr-ratio"):
        adapt_module.AdaptPlan(lr_ratio=0.0)


def test_a_round_that_loses_the_synthetic_set_is_refused(setting, tmp_path, monkeypatch) -> None:
    synthetic, footage, checkpoint = setting
    # The track's guard is made to pass; the synthetic val split says the round forgot 3 points.
    monkeypatch.setattr(adapt_module, "round_is_better", lambda after, before, plan: True)
    monkeypatch.setattr(adapt_module, "_validated", lambda ck, synthetic, device: {
        "frames": 5, "pck10": 90.0 if Path(ck) == checkpoint else 87.0, "e_q_deg": 5.0})
    out = tmp_path / "adapt"
    plan = adapt_module.AdaptPlan(rounds=2, steps=1)
    record = adapt_module.adapt(checkpoint, load_dataset(footage), "test", load_dataset(synthetic), out, plan,
                                overrides=QUICK, progress=False)
    assert [r["kept"] for r in record["rounds"][1:]] == [False]
    assert "lost 3.00 points of PCK@10 on the synthetic val split" in record["stopped"]
    assert record["kept"] == str(checkpoint)
    kept, _ = load_model(out / "adapted.pt")
    original, _ = load_model(checkpoint)
    assert all(torch.equal(a, b) for a, b in zip(kept.state_dict().values(), original.state_dict().values()))


def test_tta_reestimates_only_the_normalisation_statistics(setting, tmp_path) -> None:
    _, footage, checkpoint = setting
    model, cfg = load_model(checkpoint)
    layers = adapt_module.normalisation_layers(model)
    assert layers
    before = {k: v.clone() for k, v in model.state_dict().items()}
    boxes = np.tile(np.array([[10.0, 10.0, 120.0, 100.0]]), (12, 1))
    assert adapt_module.reestimate_statistics(model, cfg, load_dataset(footage), "test", boxes) == 12
    changed = {k for k, v in model.state_dict().items() if not torch.equal(v, before[k])}
    assert changed and all(k.endswith(("running_mean", "running_var", "num_batches_tracked")) for k in changed)


def test_tta_tracks_with_the_commands_overrides(setting, tmp_path, capsys) -> None:
    """``--mode tta`` steers its trackings with the eval.* / infer.* / track.* overrides (a sure
    threshold of 1 leaves no frame supported) and refuses a key it would have nothing to apply to."""
    synthetic, footage, checkpoint = setting
    common = ["adapt", "--mode", "tta", "--checkpoint", str(checkpoint), "--data", str(footage), "--split", "test",
              "--synthetic", str(synthetic), "--device", "cpu", "--no-progress"]
    assert main(common + ["--out", str(tmp_path / "sure"), "track.sure_confidence=1.0"]) == 0
    record = json.loads((tmp_path / "sure" / "adapt.json").read_text())
    assert [entry["supported_share"] for entry in record["rounds"]] == [0.0, 0.0]
    assert main(common + ["--out", str(tmp_path / "train"), "train.batch_size=4"]) == 2
    assert "--mode tta trains nothing, so train.batch_size=4 has nothing to apply to" in capsys.readouterr().err
    assert not (tmp_path / "train" / "adapt.json").exists()


def test_bad_input_is_refused_before_any_training(setting, tmp_path, capsys) -> None:
    synthetic, footage, checkpoint = setting
    other = write_dataset(tmp_path / "other", {"train": ["RT000"]}, frames=3)
    points = json.loads((other / "points.json").read_text())
    points["keypoints"] = [[2 * v for v in p] for p in points["keypoints"]]  # a spacecraft twice the size
    (other / "points.json").write_text(json.dumps(points))
    common = ["adapt", "--data", str(footage), "--split", "test", "--out", str(tmp_path / "x"), "--device", "cpu"]
    assert main(common + ["--checkpoint", str(checkpoint), "--synthetic", str(other)]) == 2
    assert "a synthetic set of another spacecraft" in capsys.readouterr().err
    onnx = tmp_path / "model.onnx"
    onnx.write_bytes(b"")
    assert main(common + ["--checkpoint", str(onnx), "--synthetic", str(synthetic)]) == 2
    assert "cannot be fine-tuned" in capsys.readouterr().err
    assert main(common + ["--checkpoint", str(checkpoint), "--synthetic", str(synthetic), "--rounds", "0"]) == 2
    assert not (tmp_path / "x" / "round-1").exists()


def _benchmark():
    """benchmarks/adapt.py as a module (it is a script, not part of the package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("adapt_benchmark", Path(__file__).parents[1] / "benchmarks" / "adapt.py")
    benchmark = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(benchmark)
    return benchmark


def test_the_benchmark_keeps_rows_another_run_wrote_meanwhile(tmp_path) -> None:
    benchmark = _benchmark()
    results = tmp_path / "results.json"
    row = {"seed": 0, "arm": "a", "look": "polygons", "model": "MA", "value": 1}
    benchmark.merged(results, [row])
    benchmark.merged(results, [{**row, "seed": 1}])  # another seed's run, started before the first wrote
    rows = benchmark.merged(results, [{**row, "value": 2}])  # the same row again replaces it
    assert sorted((r["seed"], r["value"]) for r in rows) == [(0, 2), (1, 1)]
    assert json.loads(results.read_text()) == rows


def test_the_benchmark_reads_its_footage_kind_and_keeps_each_kinds_rows(tmp_path) -> None:
    benchmark = _benchmark()
    assert benchmark.parse_long("long:10x150") == (10, 150)
    for bad in ("long:10", "short:10x150", "long:0x150", "long:10x8", "long:axb"):
        with pytest.raises(ValueError, match="expected halves, long:NxF"):
            benchmark.parse_long(bad)
    assert benchmark.parse_train("train:160") == 160
    for bad in ("train:0", "train:", "train:x", "tra:160"):
        with pytest.raises(ValueError, match="or train:N"):
            benchmark.check_footage(bad)
    assert benchmark.footage_label("train:160", 1, 10.0) == "train:160 views<=10"
    row = {"seed": 0, "arm": "a", "look": "camera", "model": "MA", "value": 1}  # written before footage kinds
    benchmark.merged(tmp_path / "results.json", [row])
    rows = benchmark.merged(tmp_path / "results.json", [{**row, "footage": "long:10x150", "value": 2}])
    assert sorted(r["value"] for r in rows) == [1, 2]  # a long-footage row beside the halves' row


def _per_sequence(folder: Path, rows: list[tuple[str, int, float, float]]) -> Path:
    folder.mkdir(parents=True)
    lines = ["sequence,labelled_frames,pck10_pred,e_q_deg"] + [f"{n},{f},{p},{q}" for n, f, p, q in rows]
    (folder / "per_sequence.csv").write_text("\n".join(lines) + "\n")
    return folder


def test_the_benchmarks_change_is_paired_over_sequences_with_its_interval(tmp_path) -> None:
    benchmark = _benchmark()
    before = _per_sequence(tmp_path / "before", [("A", 16, 90.0, 10.0), ("B", 16, 80.0, 20.0), ("C", 32, 70.0, 5.0)])
    same = benchmark.paired_change(before, before)
    assert same == {"pck10": [0.0, 0.0, 0.0], "e_q_deg": [0.0, 0.0, 0.0]}
    # Every sequence 2 points up: the change is 2 whatever sequences are drawn, however they score.
    up = _per_sequence(tmp_path / "up", [("C", 32, 72.0, 4.0), ("A", 16, 92.0, 9.0), ("B", 16, 82.0, 19.0)])
    assert benchmark.paired_change(before, up)["pck10"] == pytest.approx([2.0, 2.0, 2.0])
    assert benchmark.paired_change(before, up)["e_q_deg"] == pytest.approx([-1.0, -1.0, -1.0])
    # One sequence of three gains: the change is its frames' share of the gain, the interval spans 0.
    one = _per_sequence(tmp_path / "one", [("A", 16, 98.0, 10.0), ("B", 16, 80.0, 20.0), ("C", 32, 70.0, 5.0)])
    mean, low, high = benchmark.paired_change(before, one)["pck10"]
    assert mean == pytest.approx(2.0) and low == 0.0 and high > mean
    other = _per_sequence(tmp_path / "other", [("A", 16, 90.0, 10.0), ("D", 16, 80.0, 20.0), ("C", 32, 70.0, 5.0)])
    with pytest.raises(ValueError, match="not the same sequences"):
        benchmark.paired_change(before, other)
    kept = {"rounds": [{"round": 0}, {"round": 1, "kept": True}, {"round": 2, "kept": False}]}
    assert benchmark.changed_model(kept) and not benchmark.changed_model({"rounds": [{"round": 0}, {"kept": False}]})
    row = {"self-training": {"change": same}, "tta": {}}
    assert benchmark.complete(row, rest=False) and not benchmark.complete(row, rest=True)
    assert not benchmark.complete({"self-training": {}, "tta": {}}, rest=False)  # a row from before the interval
    assert not benchmark.complete({"self-training": {"change": same}}, rest=False)  # its TTA removed to run again
    assert not benchmark.complete(row, rest=False, audit=True)
    assert benchmark.complete({"self-training": {"change": same, "refused": None}, "tta": {}}, rest=False, audit=True)
    cell = {"pck10_pred": 95.0, "e_q_deg": 10.0}
    refused = {"round": 1, "why": "round 1 lost 0.87 points of PCK@10 on the synthetic val split; the previous model is kept",
               "after": cell, "after_in_domain": cell, "change": {"pck10": [1.0, 0.5, 1.5]},
               "change_in_domain": {"pck10": [-0.1, -0.6, 0.3]}}
    audited = {"seed": 1, "look": "polygons", "footage": "train:160",
               "self-training": {"after": cell, "after_in_domain": cell, "refused": refused}}
    shown = benchmark.refused_table([audited, {**audited, "self-training": {"refused": None}}])
    assert shown.count("\n") == 3 and "| round 1 | lost 0.87 points of PCK@10 on the synthetic val split |" in shown
    assert "+1.00 [+0.50, +1.50]" in shown and "-0.10 [-0.60, +0.30]" in shown
    assert benchmark.refused_table([]) == ""


def test_a_footage_with_no_sure_frame_says_where_its_confidences_lie():
    from types import SimpleNamespace

    from spacepose.config import load_config

    cfg = load_config("cpu")
    confidence = np.array([[0.5, 0.7], [0.6, 0.6], [np.nan, 0.2]])  # frame means 0.6, 0.6, 0.1
    run = SimpleNamespace(predictions=SimpleNamespace(confidence=confidence))
    note = adapt_module._confidence_note(run, cfg)
    assert note.startswith("the keypoints' mean confidence reached at most 0.60 against track.sure_confidence 0.8, "
                           "median 0.60; track.confidence_scale=validation")


def test_track_overrides_steer_the_tracking(setting, tmp_path) -> None:
    synthetic, footage, checkpoint = setting  # its config: every frame sure (track.sure_confidence 0)
    plan = adapt_module.AdaptPlan(rounds=1, steps=1)
    record = adapt_module.adapt(checkpoint, load_dataset(footage), "test", load_dataset(synthetic), tmp_path / "a",
                                plan, overrides=QUICK + ["track.sure_confidence=1.0"], progress=False)
    assert record["rounds"][0]["supported_share"] == 0.0 and len(record["rounds"]) == 1
    assert "against track.sure_confidence 1," in record["stopped"]
    assert record["kept"] == str(checkpoint)


def test_every_round_is_tracked_at_the_starting_models_resolved_sure_threshold(setting, tmp_path) -> None:
    from spacepose.config import config_to_dict
    from spacepose.models.network import build_model
    from spacepose.weights.checkpoint import save_checkpoint

    synthetic, footage, _ = setting
    cfg = tiny_config()
    cfg.track.confidence_scale = "validation"  # read on the model's scale: 0.8 x 0.0 / 0.97, every frame sure
    torch.manual_seed(0)
    start = tmp_path / "scaled.pt"
    save_checkpoint(start, {"model": build_model(cfg).state_dict(), "config": config_to_dict(cfg),
                            "metrics": {"confidence_median": 0.0}})
    plan = adapt_module.AdaptPlan(rounds=1, steps=1)
    record = adapt_module.adapt(start, load_dataset(footage), "test", load_dataset(synthetic), tmp_path / "a", plan,
                                overrides=QUICK, progress=False)
    assert record["rounds"][0]["supported_share"] > 0.0 and len(record["rounds"]) == 2
    # the round's own validation scale is another; its track uses the start's threshold, stated absolutely
    _, round_cfg = load_model(tmp_path / "a" / "round-1" / "best.pt")
    assert (round_cfg.track.confidence_scale, round_cfg.track.sure_confidence) == ("absolute", 0.0)


def test_pseudo_labels_need_the_views_to_agree_when_asked(setting) -> None:
    from spacepose.config import with_overrides

    _, footage, checkpoint = setting
    model, cfg = load_model(checkpoint)
    cfg = with_overrides(cfg, ["eval.test_rotations=4", "data.augment.rotation_deg=180", "eval.view_spread=true"])
    run = track_split(model, cfg, load_dataset(footage), "test", torch.device("cpu"), smooth=True, progress=False)
    spread = run.predictions.view_spread_deg
    assert spread.min() < spread.max()  # a random network's views: some agree better than others
    threshold = float(spread.min() + spread.max()) / 2
    assert adapt_module.trusted_views(run, None) is run
    narrowed = adapt_module.trusted_views(run, threshold)
    for before, after in ((run.online, narrowed.online), (run.smoothed, narrowed.smoothed)):
        np.testing.assert_array_equal(after.supported, before.supported & (spread <= threshold))
        np.testing.assert_array_equal(after.q, before.q)  # the poses stay; only what is trusted narrows
    assert 0 < adapt_module.tracked_poses(narrowed)[2].sum() < adapt_module.tracked_poses(run)[2].sum()
    plain = track_split(model, with_overrides(cfg, ["eval.view_spread=false"]), load_dataset(footage), "test",
                        torch.device("cpu"), smooth=True, progress=False)
    with pytest.raises(ValueError, match="eval.view_spread=true"):
        adapt_module.trusted_views(plain, threshold)
    with pytest.raises(ConfigError, match="--max-view-spread 0.0: expected an angle in"):
        adapt_module.AdaptPlan(max_view_spread_deg=0.0)


def _cube_obj(path: Path, corners: np.ndarray) -> Path:
    """An OBJ of the box whose corners are ``corners`` (8, 3) (x, y, z each at its two values)."""
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    vertices = [[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    lines = [f"v {x} {y} {z}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}\nf {a + 1} {c + 1} {d + 1}" for a, b, c, d in quads]
    path.write_text("\n".join(lines) + "\n")
    return path


def _with_generator(root: Path, generator: dict) -> None:
    info = json.loads((root / "dataset.json").read_text())
    (root / "dataset.json").write_text(json.dumps({**info, "generator": generator}))


def test_pseudo_label_visibility_is_the_known_meshs_self_occlusion(setting, tmp_path) -> None:
    import shutil

    from spacepose.atomic import file_sha256
    from spacepose.synthetic.labels import mesh_visibility

    synthetic, footage, checkpoint = setting
    dataset = load_dataset(footage)
    assert adapt_module.known_mesh(load_dataset(synthetic), dataset.keypoints_3d)[0] is None  # no generator record
    mesh_file = _cube_obj(tmp_path / "box.obj", dataset.keypoints_3d)
    record = {"file": str(mesh_file), "sha256": file_sha256(mesh_file), "mesh_to_body": np.eye(4).tolist(),
              "keypoints": {"points_m": dataset.keypoints_3d.tolist()}}
    generated = tmp_path / "synthetic"
    shutil.copytree(synthetic, generated)
    _with_generator(generated, {"name": "spacepose.synthetic", "model": "mesh:box.obj", "mesh": record})
    mesh, note = adapt_module.known_mesh(load_dataset(generated), dataset.keypoints_3d)
    assert mesh is not None and note == f"self-occlusion of {mesh_file}" and len(mesh.triangles) == 12
    halved, note = adapt_module.known_mesh(load_dataset(generated), 0.5 * dataset.keypoints_3d)  # a mock-up's points
    assert "at 0.5 x its size" in note
    np.testing.assert_allclose(halved.triangles, 0.5 * mesh.triangles)

    model, cfg = load_model(checkpoint)
    run = track_split(model, cfg, dataset, "test", torch.device("cpu"), smooth=True, progress=False)
    frames = [f for s in adapt_module.pseudo_sequences(run, dataset, "test", 0.0, mesh) for f in s.frames]
    cam = dataset.camera
    for frame in frames:  # confidence 0 would call every keypoint visible; the box hides its far corners
        expected = mesh_visibility(frame.q, frame.t, dataset.keypoints_3d, mesh.triangles, cam.K, cam.dist,
                                   (cam.width, cam.height), mesh.length_scale)
        np.testing.assert_array_equal(frame.visibility, expected)
    assert 0 < sum(int((~f.visibility).sum()) for f in frames) < 8 * len(frames)

    mesh_file.write_text(mesh_file.read_text() + "# edited\n")
    changed, note = adapt_module.known_mesh(load_dataset(generated), dataset.keypoints_3d)
    assert changed is None and "changed since the synthetic set was generated" in note
    _with_generator(generated, {"name": "spacepose.synthetic", "model": "fleet"})
    assert "(a fleet)" in adapt_module.known_mesh(load_dataset(generated), dataset.keypoints_3d)[1]


def test_a_generated_synthetic_set_of_the_built_in_model_gives_its_mesh(tmp_path) -> None:
    from spacepose.synthetic.spacecraft import proba2_model

    model = proba2_model()
    root = write_dataset(tmp_path / "synthetic", {"train": ["RT000"]}, frames=2)
    _with_generator(root, {"name": "spacepose.synthetic", "model": "proba2-like"})
    mesh, note = adapt_module.known_mesh(load_dataset(root), model.keypoints)
    assert note == "self-occlusion of the built-in Proba-2-like model" and mesh.length_scale == pytest.approx(1.0)
    np.testing.assert_allclose(mesh.triangles, model.mesh.triangles())
    other, note = adapt_module.known_mesh(load_dataset(root), model.keypoints[::-1])
    assert other is None and "not the footage's points.json at any one scale" in note
