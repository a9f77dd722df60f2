"""From video to forecast: OpenCV flow + ROI pooling, the rendered synthetic video, the
flow converter, ``nemo_lab.run.predict`` end to end and the TorchScript export."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from nemo_lab.cli.main import main as cli
from nemo_lab.core.errors import DataError
from nemo_lab.data.sources.store import read_dataset
from nemo_lab.data.synthetic.config import WorldConfig
from nemo_lab.data.synthetic.demo import write_video_inputs
from nemo_lab.data.synthetic.generate import generate_with_scene
from nemo_lab.data.synthetic.render import rendered_track_flow
from nemo_lab.data.video import roi_pool
from nemo_lab.run.checkpoint import load_trained
from nemo_lab.run.export import MeanForecaster, example_inputs, export
from nemo_lab.run.predict import PredictConfig, predict
from nemo_lab.run.train import run
from tests.conftest import compose_config

VIDEO_WORLD = WorldConfig(videos=3, seed=5, min_frames=60, max_frames=70, agents_per_video=10)


def test_roi_pool_matches_a_plain_loop():
    rng = np.random.default_rng(0)
    flow = rng.normal(size=(60, 80, 2)).astype(np.float32)
    boxes = np.array([[3.2, 4.7, 40.1, 33.3], [0.0, 0.0, 80.0, 60.0], [70.5, 50.2, 79.9, 59.9]])
    pooled = roi_pool(flow, boxes)
    for b, (x1, y1, x2, y2) in enumerate(boxes):
        xs, ys = np.linspace(x1, x2, 6), np.linspace(y1, y2, 6)
        for i in range(5):
            for j in range(5):
                c0, c1 = (
                    int(np.floor(xs[j])),
                    max(int(np.ceil(xs[j + 1])), int(np.floor(xs[j])) + 1),
                )
                r0, r1 = (
                    int(np.floor(ys[i])),
                    max(int(np.ceil(ys[i + 1])), int(np.floor(ys[i])) + 1),
                )
                expected = flow[r0 : min(r1, 60), c0 : min(c1, 80)].reshape(-1, 2).mean(0)
                np.testing.assert_allclose(pooled[b, i, j], expected, rtol=1e-5, atol=1e-5)


def test_opencv_flow_on_rendered_frames_agrees_with_the_analytic_field():
    """Pearson correlation over every ROI cell of every track (0 = chance). The analytic field
    ignores occlusion, the rendered frames do not, so crowded junctions pull it down."""
    recs, scene = generate_with_scene(replace(VIDEO_WORLD, videos=6))
    analytic, opencv = [], []
    for v, rec in enumerate(recs):
        flows = rendered_track_flow(scene, v, rec, 0.25)
        for track, flow in zip(rec.tracks, flows, strict=True):
            analytic.append(track.flow[1:].reshape(-1))
            opencv.append(flow[1:].reshape(-1))
    corr = np.corrcoef(np.concatenate(analytic), np.concatenate(opencv))[0, 1]
    print(f"correlation of analytic and OpenCV (DIS on rendered frames) ROI flow: {corr:.3f}")
    assert corr > 0.5


def test_rendered_flow_dataset_trains(tmp_path):
    cfg = compose_config(
        "+experiment=rnn_p_imu",
        "debug=smoke",
        "logger.tensorboard=false",
        "data.synthetic.flow=rendered",
        "data.synthetic.videos=6",
    )
    payload = run(cfg, tmp_path, experiment="rnn_p_imu")
    assert payload["box"]["flow"] is True and np.isfinite(payload["box"]["ade_px"])


def _predict_config(ckpt, inputs: dict, out, **overrides) -> PredictConfig:
    """Predict settings for the rendered test video and its CSVs."""
    fields = {
        "ckpt": str(ckpt),
        "video": str(inputs["video"]),
        "tracks": str(inputs["tracks"]),
        "imu": str(inputs["imu"]),
        "out": str(out),
    }
    return PredictConfig(**{**fields, **overrides})


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("trained")
    cfg = compose_config("+experiment=rnn_ae", "debug=smoke", "logger.tensorboard=false")
    run(cfg, out, experiment="rnn_ae")
    return next((out / "checkpoints" / "joint").glob("best-*.ckpt"))


@pytest.fixture(scope="module")
def video_inputs(tmp_path_factory):
    return write_video_inputs(VIDEO_WORLD, 0, tmp_path_factory.mktemp("video"), 0.25)


def test_flow_converter_builds_a_valid_dataset(video_inputs, tmp_path):
    out = tmp_path / "ds"
    args = [f"{k}={video_inputs[k]}" for k in ("video", "tracks", "imu")]
    assert cli(["data", "from-video", *args, f"out={out}"]) == 0
    dataset = read_dataset(out)
    assert dataset.has_flow and dataset.recordings[0].image_size == (480, 300)


def test_predict_end_to_end_on_a_rendered_video(trained_run, video_inputs, tmp_path):
    cfg = _predict_config(str(trained_run), video_inputs, str(tmp_path / "pred"), k=4)
    paths = predict(cfg)
    lines = [json.loads(line) for line in paths["forecasts"].read_text().splitlines()]
    assert lines and {line["mode"] for line in lines} == {0, 1, 2, 3}
    first = lines[0]
    assert len(first["boxes"]) == 20 and len(first["boxes"][0]) == 4
    assert first["centre_std_px"] is not None and len(first["centre_std_px"]) == 20
    assert paths["video"].stat().st_size > 10_000


def test_predict_names_mismatched_frames(trained_run, video_inputs, tmp_path):
    imu = tmp_path / "short_imu.csv"
    imu.write_text("\n".join(video_inputs["imu"].read_text().splitlines()[:20]) + "\n")
    cfg = _predict_config(str(trained_run), video_inputs, str(tmp_path), imu=str(imu))
    with pytest.raises(DataError, match="no ego odometry for"):
        predict(cfg)


def test_export_matches_eager_in_deterministic_mode(trained_run, tmp_path):
    path = export(trained_run, tmp_path / "forecaster.pt")
    scripted = torch.jit.load(str(path))
    trained = load_trained(trained_run)
    eager = MeanForecaster(trained.task.box, trained.task.ego)
    inputs = example_inputs(10, batch=7)
    with torch.no_grad():
        torch.testing.assert_close(scripted(*inputs), eager(*inputs))


def test_predict_and_export_command_lines():
    from nemo_lab.run.predict import parse

    cfg = parse(["ckpt=a.ckpt", "video=v.mp4", "tracks=t.csv", "imu=i.csv", "k=3"])
    assert cfg.k == 3 and cfg.out == "predictions"
    with pytest.raises(SystemExit, match="bad arguments"):
        parse(["video=v.mp4", "k=three"])
    from nemo_lab.run.export import main as export_main

    assert export_main(["ckpt=/nowhere/x.ckpt"]) == 1


def test_predict_refuses_a_row_with_an_orb_prior(video_inputs, tmp_path):
    cfg = compose_config("+experiment=rnn_p_orb", "debug=smoke", "logger.tensorboard=false")
    run(cfg, tmp_path / "orb", experiment="rnn_p_orb")
    ckpt = next((tmp_path / "orb" / "checkpoints" / "joint").glob("best-*.ckpt"))
    args = _predict_config(str(ckpt), video_inputs, str(tmp_path / "pred"))
    with pytest.raises(DataError, match=r"ego\.source: this row's ego stream reads ORB odometry"):
        predict(args)
