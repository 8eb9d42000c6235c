"""End-to-end evaluation, prediction and comparison on tiny datasets the tests write themselves."""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from spacepose import inference
from spacepose.cli import compare as compare_cli
from spacepose.cli import evaluate as evaluate_cli
from spacepose.cli import predict as predict_cli
from spacepose.config import Config, ConfigError, config_to_dict, validate_config
from spacepose.data import load_dataset
from spacepose.data.neutral import (
    write_camera_json,
    write_dataset_json,
    write_points_json,
    write_split_lists,
    write_table_csv,
)
from spacepose.data.records import Camera, DataError, Frame
from spacepose.data.samples import TripletDataset
from spacepose.geometry import bounding_box, project_points, quat_from_axis_angle
from spacepose.models import build_model
from spacepose.pipeline import evaluate
from spacepose.reports import comparison as compare
from spacepose.reports.files import PREDICTION_COLUMNS, read_predictions_csv
from spacepose.weights.checkpoint import save_checkpoint

torch.set_num_threads(1)

WIDTH, HEIGHT = 160, 120
CAMERA = Camera(K=np.array([[200.0, 0, 79.5], [0, 200.0, 59.5], [0, 0, 1]]), dist=np.zeros(5), width=WIDTH, height=HEIGHT)
POINTS = 0.5 * np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1.2, 1)], dtype=np.float64)


def tiny_config(motion_aware: bool = True, name: str = "tiny") -> Config:
    """A model small enough for a test: 64x64 crops, one ViT block of width 32, DIS flow."""
    cfg = Config(name=name, num_keypoints=len(POINTS))
    cfg.data.input_size = (64, 64)
    cfg.data.gap = 2
    cfg.data.workers = 0
    cfg.model.motion_aware = motion_aware
    enc = cfg.model.encoder
    enc.embed_dim, enc.depth, enc.num_heads, enc.patch_size, enc.drop_path, enc.weights = 32, 1, 2, 16, 0.0, None
    cfg.model.flow.model, cfg.model.flow.weights = "dis", None
    cfg.model.fusion.num_heads = 2
    cfg.model.head.deconv_channels, cfg.model.head.fusion_channels, cfg.model.head.dilations = 16, 8, (1, 2)
    cfg.eval.batch_size = 4
    cfg.train.amp = "none"
    validate_config(cfg)
    return cfg


def _render(path: Path, uv: np.ndarray) -> None:
    """A dark frame with the spacecraft drawn as the bright hull of its projected keypoints."""
    image = np.full((HEIGHT, WIDTH, 3), 12, np.uint8)
    hull = cv2.convexHull(np.round(uv).astype(np.int32))
    cv2.fillConvexPoly(image, hull, (200, 170, 90))
    for p in np.round(uv).astype(int):
        cv2.circle(image, (int(p[0]), int(p[1])), 2, (255, 255, 255), -1)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), image)


def write_dataset(root: Path, splits: dict[str, list[str]], frames: int = 6, unlabelled: tuple[str, ...] = ()) -> Path:
    """A neutral dataset of slowly tumbling boxes 4.5-6 m away (every keypoint inside the image)."""
    write_dataset_json(root / "dataset.json", {"source": "synthetic", "image_size": [WIDTH, HEIGHT], "fps": 10.0,
                                               "num_keypoints": len(POINTS)})
    write_camera_json(root / "camera.json", CAMERA)
    write_points_json(root / "points.json", POINTS, [f"corner{i}" for i in range(len(POINTS))])
    write_split_lists(root, splits)
    seed = 0
    for split, names in splits.items():
        rows = []
        for name in names:
            rng = np.random.default_rng(seed)
            seed += 1
            axis = rng.normal(size=3)
            for i in range(frames):
                q = quat_from_axis_angle(axis, 0.4 + 0.08 * i)
                t = np.array([0.2 * np.sin(i), -0.1, 4.5 + 0.25 * i + 0.3 * seed])
                uv = project_points(q, t, POINTS, CAMERA.K)
                path = (root / "images" / name / f"img{i:03d}_{name}.png").resolve()
                _render(path, uv)
                if split in unlabelled:
                    rows.append(Frame(path, name, i, i / 10.0))
                else:
                    rows.append(Frame(path, name, i, i / 10.0, q, t, uv, np.ones(len(POINTS), bool), bounding_box(uv)))
        write_table_csv(root / f"{split}.csv", rows, len(POINTS))
    return root


def save_tiny_checkpoint(path: Path, cfg: Config, seed: int = 0) -> Path:
    torch.manual_seed(seed)
    model = build_model(cfg)
    save_checkpoint(path, {"model": model.state_dict(), "config": config_to_dict(cfg), "epoch": 0, "step": 0})
    return path


def _run(module, argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    module.add_arguments(parser)
    return module.run(parser.parse_args(argv))


@pytest.fixture(scope="module")
def labelled_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("labelled"), {"train": ["RT000"], "test": ["RT001", "RT002"]})


@pytest.fixture(scope="module")
def generated_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The project's synthetic generator: 4 sequences of 6 rendered 160x120 frames, test = RT002, RT003."""
    from spacepose.synthetic.writer import GeneratorOptions, generate_dataset

    root = tmp_path_factory.mktemp("generated") / "data"
    options = GeneratorOptions(sequences=4, frames=6, width=160, height=120, seed=1, workers=1, splits=(25.0, 25.0, 50.0))
    return generate_dataset(root, options, progress=False)


def test_evaluate_command_writes_every_file(generated_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    ckpt = save_tiny_checkpoint(tmp_path / "tiny.pt", tiny_config())
    out = tmp_path / "eval"
    code = _run(evaluate_cli, ["--checkpoint", str(ckpt), "--data", str(generated_data), "--split", "test",
                           "--out", str(out), "--device", "cpu", "--overlays", "3", "--batch-size", "5"])
    assert code == 0
    for name in ("metrics.json", "report.md", "predictions.csv", "keypoints.csv", "per_sequence.csv",
                 "per_sequence_pck.png", "pck_filtering.csv", "by_distance.csv"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert len(list((out / "overlays").glob("*.png"))) == 3
    assert not list(out.rglob("*.tmp"))  # no temporary file left behind

    result = json.loads((out / "metrics.json").read_text())
    assert result["labelled"] and result["evaluation"]["frames"] == 12
    assert result["dataset"]["split"] == "test" and result["setup"] == "tiny"
    for key in ("pck1_pred", "pck5_gt", "pck10_gt", "e_t", "e_q_deg", "e_q_rad", "e_pose", "speed_score",
                "speed_score_thresholded", "failure_rate", "pose_failures"):
        assert key in result["metrics"], key
    assert result["failures"]["count"] == result["metrics"]["pose_failures"]

    with open(out / "predictions.csv", newline="") as handle:
        assert tuple(next(csv.reader(handle))) == PREDICTION_COLUMNS
    preds = read_predictions_csv(out / "predictions.csv")
    assert sorted(preds["filename"]) == sorted(f"img{i:03d}_{s}.png" for s in ("RT002", "RT003") for i in range(6))
    with open(out / "per_sequence.csv", newline="") as handle:
        assert [row["sequence"] for row in csv.DictReader(handle)] == ["RT002", "RT003"]
    report = (out / "report.md").read_text()
    for text in ("PCK@10", "PCK filtering", "per_sequence_pck.png", "overlays/", "Errors against distance"):
        assert text in report
    assert "PnP failures" in capsys.readouterr().out


class ReplayGroundTruth(torch.nn.Module):
    """A perfect 'model': returns the ground-truth H_t of the samples, in loader order.

    A batch may come again turned by quarter turns (``eval.test_rotations``): the maps are then
    turned the same way, as a perfectly turn-equivariant network's would be.
    """

    uses_flow = False

    def __init__(self, samples: TripletDataset):
        super().__init__()
        self.samples = samples
        self.batch_start = 0
        self.batch_size = 0
        self.turns_seen: list[int] = []

    def _turn_of(self, images: torch.Tensor, start: int, turns: range) -> int | None:
        if start + images.shape[0] > len(self.samples):
            return None
        items = [self.samples[start + b]["images"] for b in range(images.shape[0])]
        for k in turns:
            if all(torch.equal(torch.rot90(item, k, dims=(-2, -1)), image.cpu()) for item, image in zip(items, images)):
                return k
        return None

    def forward(self, images: torch.Tensor, flow: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        k = self._turn_of(images, self.batch_start, range(1, 4)) if self.batch_size == images.shape[0] else None
        if k is None:  # not a turned view of the last batch: the loader's next batch, unturned
            self.batch_start += self.batch_size
            self.batch_size = images.shape[0]
            k = self._turn_of(images, self.batch_start, range(1))
            assert k == 0, "the loader must deliver the samples in order"
        self.turns_seen.append(k)
        maps = torch.stack([self.samples[self.batch_start + b]["heatmaps"][1] for b in range(images.shape[0])])
        return {"final": torch.rot90(maps, k, dims=(-2, -1))}


@pytest.mark.parametrize("data", ["labelled_data", "generated_data"])
def test_perfect_heatmaps_give_exact_keypoints_and_poses(data: str, tmp_path: Path, request: pytest.FixtureRequest) -> None:
    cfg = tiny_config(motion_aware=False)
    dataset = load_dataset(request.getfixturevalue(data))
    model = ReplayGroundTruth(TripletDataset(dataset, "test", inference.inference_config(cfg), train=False))
    result = evaluate.evaluate_model(model, cfg, dataset, "test", tmp_path / "oracle", device="cpu", overlays=1, progress=False)
    m = result["metrics"]
    assert m["pck10_pred"] == pytest.approx(100.0) and m["pck10_gt"] == pytest.approx(100.0)
    # DARK decoding of clean Gaussians is far below the 1 % limit (about 0.6 image px here).
    assert m["pck1_gt"] == pytest.approx(100.0)
    assert m["pose_failures"] == 0
    assert m["e_t"] < 1e-3 and m["e_q_deg"] < 0.05
    rows = list(csv.DictReader(open(tmp_path / "oracle" / "pck_filtering.csv")))
    assert rows[0]["setup"] == "No filtering" and float(rows[-1]["data_pct"]) == pytest.approx(100.0)


@pytest.mark.parametrize("turns", [1, 2, 3, 4])
def test_turned_flow_follows_the_turned_pixels(turns: int) -> None:
    """A point p of I_t moving by d: after turning the crops, the flow at p's new place must be the
    displacement between the turned p and the turned p + d (the turn of rot90, applied k times)."""
    size = 8
    rng = np.random.default_rng(turns)
    flow = torch.from_numpy(rng.normal(size=(1, 2, 2, size, size))).float()
    turned = inference.rotate_flow(flow, turns)

    def turn(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        for _ in range(turns):  # rot90 on (H, W) sends pixel (x, y) to (y, W - 1 - x)
            x, y = y, size - 1 - x
        return x, y

    for x, y in [(0, 0), (5, 2), (7, 3), (1, 6)]:
        u, v = flow[0, 1, :, y, x].numpy()
        x0, y0 = turn(np.float64(x), np.float64(y))
        x1, y1 = turn(x + u, y + v)
        np.testing.assert_allclose(turned[0, 1, :, int(y0), int(x0)].numpy(), [x1 - x0, y1 - y0], rtol=1e-6, atol=1e-6)
    assert torch.equal(inference.rotate_flow(flow, 0), flow)


def test_averaging_turned_views_keeps_perfect_heatmaps_exact(labelled_data: Path, tmp_path: Path) -> None:
    """Each turned view's maps must be turned back before averaging: a wrong direction would move
    every keypoint off its place and break the exact poses."""
    cfg = tiny_config(motion_aware=False)
    cfg.data.augment.rotation_deg = 180.0
    cfg.eval.test_rotations = 4
    validate_config(cfg)
    dataset = load_dataset(labelled_data)
    model = ReplayGroundTruth(TripletDataset(dataset, "test", inference.inference_config(cfg), train=False))
    result = evaluate.evaluate_model(model, cfg, dataset, "test", tmp_path / "turns", device="cpu", overlays=0, progress=False)
    assert sorted(set(model.turns_seen)) == [0, 1, 2, 3] and len(model.turns_seen) == 4 * -(-12 // cfg.eval.batch_size)
    m = result["metrics"]
    assert m["pck1_gt"] == pytest.approx(100.0) and m["pose_failures"] == 0
    assert m["e_t"] < 1e-3 and m["e_q_deg"] < 0.05
    assert "4 turns of each crop (0, 90, 180, 270 deg)" in (tmp_path / "turns" / "report.md").read_text()


def test_test_rotations_need_a_model_trained_on_every_turn(labelled_data: Path, tmp_path: Path) -> None:
    checkpoint = save_tiny_checkpoint(tmp_path / "ckpt.pt", tiny_config())  # trained with +-20 deg
    with pytest.raises(ConfigError, match=r"--test-rotations = 4: the model was trained with in-plane rotations up to 20"):
        _run(evaluate_cli, ["--checkpoint", str(checkpoint), "--data", str(labelled_data), "--out", str(tmp_path / "e"),
                        "--test-rotations", "4"])
    assert not (tmp_path / "e").exists()


def test_keypoint_count_mismatch_is_a_clear_error(labelled_data: Path, tmp_path: Path) -> None:
    cfg = tiny_config()
    cfg.num_keypoints = 6
    ckpt = save_tiny_checkpoint(tmp_path / "six.pt", cfg)
    with pytest.raises(DataError, match="6 keypoints.*has 8"):
        evaluate.evaluate_checkpoint(ckpt, labelled_data, tmp_path / "eval", split="test", device="cpu", progress=False)
    assert not (tmp_path / "eval" / "metrics.json").exists()


def test_unlabelled_split_gives_predictions_and_a_clear_note(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    data = write_dataset(tmp_path / "data", {"train": ["RT000"], "test": ["RT005"]}, frames=4, unlabelled=("test",))
    ckpt = save_tiny_checkpoint(tmp_path / "tiny.pt", tiny_config())
    out = tmp_path / "eval"
    code = _run(evaluate_cli, ["--checkpoint", str(ckpt), "--data", str(data), "--out", str(out), "--device", "cpu",
                           "--overlays", "1"])
    assert code == 0
    stdout = capsys.readouterr().out
    assert "no metrics could be computed" in stdout
    assert "no metrics could be computed" in (out / "report.md").read_text()
    result = json.loads((out / "metrics.json").read_text())
    assert result["labelled"] is False and result["metrics"] == {} and result["evaluation"]["crop"] == "tracked"
    preds = read_predictions_csv(out / "predictions.csv")
    assert preds["filename"] == [f"img{i:03d}_RT005.png" for i in range(4)]
    assert not (out / "per_sequence.csv").exists()


def test_predict_command_on_a_flat_folder_with_and_without_boxes(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "data", {"test": ["RT007"]}, frames=5)
    flat = tmp_path / "frames"
    flat.mkdir()
    # Shuffled names on disk: frames must be ordered by the number in the name.
    for i in (3, 0, 4, 1, 2):
        (flat / f"img{i:03d}_RT007.png").write_bytes((data / "images" / "RT007" / f"img{i:03d}_RT007.png").read_bytes())
    ckpt = save_tiny_checkpoint(tmp_path / "tiny.pt", tiny_config())
    common = ["--checkpoint", str(ckpt), "--images", str(flat), "--camera", str(data / "camera.json"),
              "--points", str(data / "points.json"), "--device", "cpu"]
    assert _run(predict_cli, common + ["--out", str(tmp_path / "tracked")]) == 0
    tracked = read_predictions_csv(tmp_path / "tracked" / "predictions.csv")
    assert tracked["filename"] == [f"img{i:03d}_RT007.png" for i in range(5)]
    assert set(tracked["sequence"]) == {"frames"}
    assert (tmp_path / "tracked" / "keypoints.csv").is_file()

    boxes = tmp_path / "boxes.csv"
    boxes.write_text("filename,bbox_xmin,bbox_ymin,bbox_xmax,bbox_ymax\n"
                     + "".join(f"img{i:03d}_RT007.png,50,30,110,90\n" for i in range(5)))
    assert _run(predict_cli, common + ["--out", str(tmp_path / "boxed"), "--boxes", str(boxes)]) == 0
    with open(tmp_path / "boxed" / "keypoints.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [float(r["box_xmin"]) for r in rows] == [50.0] * 5  # the file's boxes were used

    boxes.write_text("filename,bbox_xmin,bbox_ymin,bbox_xmax\nimg000_RT007.png,1,2,3\n")
    with pytest.raises(DataError, match="bbox_ymax"):
        _run(predict_cli, common + ["--out", str(tmp_path / "bad"), "--boxes", str(boxes)])
    boxes.write_text("sequence,filename,bbox_xmin,bbox_ymin,bbox_xmax,bbox_ymax\n"
                     "frames,img000_RT007.png,50,30,110,90\nframes,img000_RT007.png,50,30,110,90\n")
    with pytest.raises(DataError, match="row 2: frame frames/img000_RT007.png is listed twice"):
        _run(predict_cli, common + ["--out", str(tmp_path / "twice"), "--boxes", str(boxes)])


def _metrics_file(folder: Path, setup: str, pck10: float, pck5: float, e_t: float, e_q: float, e_p: float,
                  failures: int = 0) -> Path:
    folder.mkdir(parents=True)
    # The strict means count each failure at 180 deg and E_P = pi + 1 (metrics.strict_pose_means).
    e_q_all = (e_q * (100 - failures) + 180.0 * failures) / 100
    e_p_all = (e_p * (100 - failures) + (math.pi + 1) * failures) / 100
    data = {"setup": setup, "dataset": {"root": "/data/spades", "split": "test", "source": "spades"},
            "metrics": {"pck10_pred": pck10, "pck5_pred": pck5, "pck10_gt": pck10 - 1, "pck5_gt": pck5 - 1,
                        "e_t": e_t, "e_q_deg": e_q, "e_pose": e_p, "frames": 100, "pose_failures": failures,
                        "e_q_deg_all": e_q_all, "e_pose_all": e_p_all}}
    (folder / "metrics.json").write_text(json.dumps(data))
    return folder


def test_compare_builds_table_2_with_the_best_in_bold(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    ma = _metrics_file(tmp_path / "ma" / "eval", "paper", 94.05, 84.05, 0.227, 7.57, 0.157)
    nma = _metrics_file(tmp_path / "nma", "n-ma", 92.63, 70.33, 0.375, 8.84, 0.197, failures=5)
    fe = _metrics_file(tmp_path / "fe", "fe", 15.76, 8.37, 4.88, 104.42, 2.37)
    code = _run(compare_cli, [str(tmp_path / "ma"), str(nma / "metrics.json"), str(fe), "--names", "MA", "N-MA", "FE",
                              "--out", str(tmp_path / "table")])
    assert code == 0
    text = (tmp_path / "table" / "comparison.md").read_text()
    assert text == capsys.readouterr().out
    lines = [line for line in text.splitlines() if line.startswith("| ")]
    assert lines[0].startswith("| Setup | PCK@10")
    assert lines[1] == "| MA | **94.05** | **84.05** | **0.227** | **7.57** | **0.157** | **7.57** | **0.157** |"
    # N-MA's five PnP failures leave its means over posed frames alone and raise its strict ones.
    assert lines[2] == "| N-MA | 92.63 | 70.33 | 0.375 | 8.84 | 0.197 | 17.40 | 0.394 |"
    assert lines[3].startswith("| FE | 15.76 |")
    # Without --names the rows take the configs' names.
    default = compare.comparison_table(compare.collect([ma, nma, fe]))
    assert "| paper |" in default and "| n-ma |" in default
    with pytest.raises(ValueError, match="2 names for 3"):
        compare.collect([ma, nma, fe], ["A", "B"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="found no metrics.json"):
        compare.collect([tmp_path / "empty"])


@pytest.mark.parametrize("layout", ["spark", "spades"])
def test_a_checkpoint_evaluates_on_the_published_layouts_with_their_own_camera(layout: str, tmp_path: Path) -> None:
    from data_fixtures import write_spades_fixture, write_spark_fixture

    root = tmp_path / layout
    truth = write_spark_fixture(root) if layout == "spark" else write_spades_fixture(root)
    split = "val" if layout == "spark" else "all"
    ckpt = save_tiny_checkpoint(tmp_path / "tiny.pt", tiny_config())
    result = evaluate.evaluate_checkpoint(ckpt, root, tmp_path / "eval", split=split, device="cpu", overlays=1, progress=False)
    assert result["dataset"]["format"] == layout and result["labelled"]
    np.testing.assert_allclose(result["dataset"]["camera"]["K"], truth.camera.K)  # PnP used the dataset's camera
    frames = sum(1 for key in truth.frames if key.split("/")[0] in truth.splits[split])
    assert result["evaluation"]["frames"] == frames
    assert len(read_predictions_csv(tmp_path / "eval" / "predictions.csv")["filename"]) == frames


def test_crop_sources_use_file_boxes_then_the_last_pose_then_nothing(labelled_data: Path) -> None:
    from spacepose.pose import PoseEstimate

    dataset = load_dataset(labelled_data)
    first, second = dataset.split("test")
    frames = {f.filename: f for s in (first, second) for f in s.frames}
    file_box = np.array([10.0, 10.0, 60.0, 50.0])
    previous = inference.PreviousPoseCrops(dataset)
    crops = inference.BoxesFileCrops({("RT001", "img000_RT001.png"): file_box}, previous)
    choice = crops.box(0, frames["img000_RT001.png"])
    np.testing.assert_array_equal(choice.box, file_box)
    assert choice.source == "boxes file" and not choice.rescalable
    assert crops.box(0, frames["img001_RT001.png"]) is None  # no pose yet: the frame is searched for
    q, t = np.array([0.1, 0.2, 0.0, 0.97]), np.array([0.1, 0.0, 5.0])

    def posed(t: np.ndarray, success: bool = True) -> PoseEstimate:
        return PoseEstimate(q, t, success, np.ones(len(POINTS), bool))

    none = (np.zeros((len(POINTS), 2)), np.ones(len(POINTS)))
    crops.update(0, frames["img000_RT001.png"], posed(t), *none)
    choice = crops.box(0, frames["img001_RT001.png"])
    assert choice.source == "previous pose" and choice.rescalable
    np.testing.assert_allclose(choice.box, bounding_box(project_points(q, t, POINTS, CAMERA.K)))
    assert crops.box(1, frames["img001_RT002.png"]) is None  # other sequences are tracked separately
    crops.update(0, frames["img001_RT001.png"], posed(np.array([50.0, 0.0, 5.0])), *none)  # far outside
    assert crops.box(0, frames["img002_RT001.png"]) is None


def test_whole_image_detection_crop_covers_the_image() -> None:
    from spacepose.data.crop import crop_affine, image_to_crop

    affine = crop_affine(inference.detection_box(CAMERA, 1.2), (64, 64), 1.2)
    corners = image_to_crop(np.array([[-0.5, -0.5], [WIDTH - 0.5, HEIGHT - 0.5]]), affine)
    np.testing.assert_allclose(corners[:, 0], [-0.5, 63.5])  # the longer side fills the crop
    assert corners[0, 1] > -0.5 and corners[1, 1] < 63.5  # the shorter one is padded
    box = inference.keypoint_box(np.array([[0.0, 0], [10, 0], [10, 20], [0, 20], [99, 99]]),
                               np.array([0.9, 0.9, 0.9, 0.9, 0.01]), 0.1, enlarge=2.0)
    np.testing.assert_allclose(box, [-5.0, -10.0, 15.0, 30.0])  # the weak keypoint is ignored


def test_spark_real_and_synthetic_evaluate_apart_through_split_lists(tmp_path: Path) -> None:
    """`spacepose evaluate --splits DIR --split syn`: the lists regroup the release's sequences."""
    from data_fixtures import write_spark_fixture

    root = tmp_path / "spark"
    truth = write_spark_fixture(root)
    lists = tmp_path / "lists"
    lists.mkdir()
    (lists / "syn.txt").write_text("GT000\nGT002\n")
    (lists / "real.txt").write_text("RT001\n")
    ckpt = save_tiny_checkpoint(tmp_path / "tiny.pt", tiny_config())
    status = _run(evaluate_cli, ["--checkpoint", str(ckpt), "--data", str(root), "--format", "spark", "--splits", str(lists),
                             "--split", "syn", "--out", str(tmp_path / "eval"), "--device", "cpu", "--overlays", "0"])
    assert status == 0
    result = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert result["dataset"]["split"] == "syn" and result["labelled"]
    assert result["evaluation"]["frames"] == sum(1 for key in truth.frames if key.split("/")[0] in ("GT000", "GT002"))


def test_evaluation_reads_points_json_as_the_checkpoint_was_trained(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A checkpoint trained with data.mockup_scale=divide is evaluated with the keypoints read that
    way, from disk (evaluate_checkpoint) or from a dataset loaded otherwise (evaluate_model)."""
    from data_fixtures import write_spades_fixture

    from spacepose.data import load_dataset

    root = tmp_path / "spades"
    truth = write_spades_fixture(root, mockup_scale_ratio=0.5)
    cfg = tiny_config()
    cfg.data.mockup_scale = "divide"
    ckpt = save_tiny_checkpoint(tmp_path / "tiny.pt", cfg)
    seen = []
    original = evaluate.predict_split
    monkeypatch.setattr(evaluate, "predict_split", lambda model, c, dataset, *a: seen.append(dataset) or original(model, c, dataset, *a))
    evaluate.evaluate_checkpoint(ckpt, root, tmp_path / "eval", split="all", device="cpu", overlays=0, progress=False,
                                 limit_frames=2)
    evaluate.evaluate_model(build_model(cfg), cfg, load_dataset(root), "all", tmp_path / "eval2", device="cpu",
                            limit_frames=2, overlays=0, progress=False)
    for dataset in seen:
        assert dataset.mockup_scale == "divide"
        np.testing.assert_allclose(dataset.keypoints_3d, truth.keypoints_3d * 4.0)  # metres / r^2 at r = 0.5
    assert len(seen) == 2


def test_a_handed_flow_replaces_the_models_own_estimate(labelled_data: Path) -> None:
    """``predict_annotated(flow_of=...)``: every view of every batch runs on the flow handed over."""
    cfg = inference.inference_config(tiny_config())
    dataset = load_dataset(labelled_data)
    model = build_model(cfg, load_weights=False).eval()
    seen: list[torch.Tensor | None] = []
    own_forward = model.forward

    def recording_forward(images: torch.Tensor, flow: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        seen.append(flow)
        return own_forward(images, flow)

    model.forward = recording_forward
    loader = inference.annotated_loader(cfg, dataset, "test", torch.device("cpu"), with_flow=False, workers=0)

    def handed(batch: dict) -> torch.Tensor:
        return torch.full((len(batch["images"]), 2, 2, 64, 64), 3.0)

    predictions = inference.predict_annotated(model, loader, cfg, dataset, "test", "cpu", solve_poses=False,
                                              progress=False, flow_of=handed)
    assert len(predictions.keypoints) == 12 and len(seen) == -(-12 // cfg.eval.batch_size)
    assert all(flow is not None and torch.all(flow == 3.0) for flow in seen)


def test_the_flow_reliance_benchmark_changes_the_flow_and_weighs_the_map_errors() -> None:
    import importlib.util

    path = Path(__file__).parents[1] / "benchmarks" / "flow_reliance.py"
    spec = importlib.util.spec_from_file_location("flow_reliance", path)
    benchmark = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(benchmark)

    class KnownFlow:
        def compute_flow(self, images: torch.Tensor) -> torch.Tensor:  # neighbour k's flow is k + the pixel value
            return images[:, :1, :2].float() + torch.arange(2.0).view(1, 2, 1, 1, 1)

    images = torch.randint(0, 255, (2, 3, 3, 4, 4), dtype=torch.uint8)
    batch = {"images": images, "affine": torch.eye(3).expand(2, 3, 3)}
    own = benchmark.changed_flow(KnownFlow(), batch, "own", None)
    assert torch.equal(own[:, 1] - own[:, 0], torch.ones_like(own[:, 0]))
    assert torch.count_nonzero(benchmark.changed_flow(KnownFlow(), batch, "zero", None)) == 0
    swapped = benchmark.changed_flow(KnownFlow(), batch, "swapped", None)
    assert torch.equal(swapped[:, 0], own[:, 1]) and torch.equal(swapped[:, 1], own[:, 0])
    other = {"images": images.flip(0), "affine": batch["affine"]}
    assert torch.equal(benchmark.changed_flow(KnownFlow(), batch, "clean", other), own.flip(0))
    with pytest.raises(ValueError, match="do not match"):
        benchmark.changed_flow(KnownFlow(), batch, "clean", {"images": images, "affine": 2 * batch["affine"]})

    class EchoMaps(torch.nn.Module):  # the final map is the target's, the motion-aware maps are zero
        target_slot, neighbour_slots = 1, (0, 2)

        def forward(self, images: torch.Tensor, flow: torch.Tensor) -> dict[str, torch.Tensor]:
            return {"final": targets[:, 1], "motion": torch.zeros_like(targets[:, [0, 2]])}

    targets = torch.rand(2, 3, 4, 5, 5)
    weights = torch.ones(2, 3, 4)
    weights[0, 2] = 0.0  # a neighbour map without weight counts nothing
    errors = benchmark.map_errors(EchoMaps(), [{"images": images, "heatmaps": targets, "weights": weights}],
                                  lambda batch: None)
    expected_motion = (targets[:, [0, 2]] ** 2 * weights[:, [0, 2], :, None, None]).mean().item()
    assert errors["final_mse"] == 0.0 and errors["motion_mse"] == pytest.approx(expected_motion)
