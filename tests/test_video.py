"""From video to forecast: OpenCV flow + ROI pooling, the rendered synthetic video, the
flow converter, ``nemo_lab.run.predict`` end to end and the TorchScript export."""

from __future__ import annotations

import json
import re
from dataclasses import replace

import numpy as np
import pytest
import torch

from nemo_lab.cli.main import main as cli
from nemo_lab.core.errors import DataError, UserError
from nemo_lab.data.frames import count_frames, read_frames
from nemo_lab.data.sources.store import read_dataset
from nemo_lab.data.synthetic.config import WorldConfig
from nemo_lab.data.synthetic.demo import write_video_inputs
from nemo_lab.data.synthetic.generate import generate_with_scene
from nemo_lab.data.synthetic.render import rendered_track_flow
from nemo_lab.data.video import DenseFlow, FlowConfig, roi_pool
from nemo_lab.run.export import example_inputs, export, forecaster, interface
from nemo_lab.run.predict import predict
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


class _UniformFlow:
    """Stands in for OpenCV's DIS: one pixel per frame right and down, at any size."""

    def calc(self, previous, current, _):
        return np.ones((*current.shape[:2], 2), np.float32)


def test_downscaled_flow_is_mapped_back_by_the_factor_each_side_really_shrank_by():
    """201 x 65 px at 0.5 is 100 x 32 px (sizes are whole pixels): a pixel of the small flow is
    201 / 100 px across and 65 / 32 px down, not 2 and 2."""
    dense = DenseFlow(FlowConfig("dis", "fast", 0.5))
    dense._dis = _UniformFlow()
    frame = np.zeros((65, 201), np.uint8)
    pooled = dense.pooled(frame, frame, np.array([[10.0, 10.0, 190.0, 60.0]]))
    np.testing.assert_allclose(pooled[0], np.broadcast_to([201 / 100, 65 / 32], (5, 5, 2)))
    field = dense(frame, frame)
    assert field.shape == (65, 201, 2)
    np.testing.assert_allclose(field, np.broadcast_to([201 / 100, 65 / 32], (65, 201, 2)))


@pytest.mark.parametrize(
    ("size", "downscale"),
    [((200, 20), 1.0), ((480, 300), 1e-6), ((480, 300), 0.1)],
    ids=["short wide frames", "downscaled to nothing", "downscaled below the minimum"],
)
def test_frames_too_small_for_flow_are_refused_before_opencv_sees_them(size, downscale):
    """OpenCV's DIS raised on some of these and crashed the process on others (200 x 20)."""
    width, height = size
    frame = np.random.default_rng(0).integers(0, 255, (height, width)).astype(np.uint8)
    dense = DenseFlow(FlowConfig("dis", "fast", downscale))
    with pytest.raises(DataError, match=rf"frames: {width} x {height} px, .* at least 32 px"):
        dense.pooled(frame, np.roll(frame, 1, 0), np.array([[1.0, 1.0, 10.0, 10.0]]))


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
        "logger=csv",
        "data.synthetic.flow=rendered",
        "data.synthetic.videos=6",
    )
    payload = run(cfg, tmp_path, experiment="rnn_p_imu")
    assert payload["box"]["flow"] is True and np.isfinite(payload["box"]["ade_px"])


def _predict(ckpt, inputs: dict, out, **overrides):
    """predict() with the rendered test video and its CSVs, defaults as on the command line."""
    from dataclasses import asdict

    from nemo_lab.cli.settings import PredictSettings

    fields = {k: str(v) for k, v in inputs.items()}
    settings = PredictSettings(ckpt=str(ckpt), out=str(out), **{**fields, **overrides})
    return predict(**asdict(settings))


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("trained")
    cfg = compose_config("+experiment=rnn_ae", "debug=smoke", "logger=csv")
    run(cfg, out, experiment="rnn_ae")
    return out


@pytest.fixture(scope="module")
def video_inputs(tmp_path_factory):
    return write_video_inputs(VIDEO_WORLD, 0, tmp_path_factory.mktemp("video"), 0.25)


def test_flow_converter_builds_a_valid_dataset(video_inputs, tmp_path, capsys):
    out = tmp_path / "ds"
    args = [f"{k}={video_inputs[k]}" for k in ("video", "tracks", "imu")]
    assert cli(["data", "from-video", *args, f"out={out}"]) == 0
    dataset = read_dataset(out)
    assert dataset.has_flow and dataset.recordings[0].image_size == (480, 300)
    header, *rows = video_inputs["imu"].read_text().splitlines()
    late = tmp_path / "late_imu.csv"  # one row more than the video has frames
    late.write_text("\n".join([header, *rows, f"{len(rows)},5,0"]) + "\n")
    video, tracks = (f"{k}={video_inputs[k]}" for k in ("video", "tracks"))
    assert cli(["data", "from-video", video, tracks, f"imu={late}", f"out={tmp_path / 'x'}"]) == 1
    assert f"late_imu.csv: frame_id: frame {len(rows)}, but" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_predict_end_to_end_on_a_rendered_video(trained_run, video_inputs, tmp_path):
    paths = _predict(trained_run, video_inputs, tmp_path / "pred", k=4)
    lines = [json.loads(line) for line in paths["forecasts"].read_text().splitlines()]
    assert lines and {line["mode"] for line in lines} == {0, 1, 2, 3}
    assert {line["rank"] for line in lines} == {0, 1, 2, 3}
    first = lines[0]
    assert first["rank"] == 0 and len(first["boxes"]) == 20 and len(first["boxes"][0]) == 4
    assert first["centre_std_px"] is not None and len(first["centre_std_px"]) == 20
    assert all(round(v, 2) == v for box in first["boxes"] for v in box)  # no float32 noise
    tracks = {row.split(",")[1] for row in video_inputs["tracks"].read_text().splitlines()[1:]}
    assert {line["track"] for line in lines} <= tracks  # the input's own track ids
    assert paths["video"].stat().st_size > 10_000


@pytest.mark.parametrize(
    ("overrides", "says"),
    [
        ({"fps": 0.0}, "fps: 0.0 (expected a frame rate in ("),  # fell back to the file's
        ({"flow_downscale": 0.0}, "flow.downscale: 0.0"),  # fell back to the automatic scale
        ({"seed": -1}, "seed: -1"),
        ({"k": 2, "top_modes": 3}, "top_modes: 3 (expected at most k = 2)"),  # drew 2 silently
        ({"top_modes": 2, "video_out": False}, "top_modes: 2 with video_out=false"),  # unread
    ],
)
def test_predict_refuses_zero_for_unset_and_a_seed_torch_cannot_take(
    trained_run, video_inputs, tmp_path, overrides, says
):
    with pytest.raises(UserError, match=re.escape(says)):
        _predict(trained_run, video_inputs, tmp_path / "pred", **overrides)
    assert not (tmp_path / "pred").exists()


@pytest.mark.parametrize("setting", [{"flow_preset": "medium"}, {"flow_downscale": 0.25}])
def test_a_flow_setting_for_a_row_that_reads_no_flow_is_refused(video_inputs, tmp_path, setting):
    """Const-Vel reads no flow: the setting had been taken and unread."""
    baseline = tmp_path / "cv"
    run(compose_config("+experiment=const_vel", "debug=smoke", "logger=csv"), baseline)
    key, value = next(iter(setting.items()))
    with pytest.raises(DataError, match=re.escape(f"{key}: {value!r}, but this row reads no")):
        _predict(baseline, video_inputs, tmp_path / "pred", k=2, **setting)
    assert not (tmp_path / "pred" / "forecasts.jsonl").exists()


def test_a_one_based_tracks_file_read_with_its_offset_gives_the_same_forecasts(
    trained_run, video_inputs, tmp_path
):
    """``frame_offset`` is the tracks file's: its frames are renumbered from 0, the IMU's and
    the output's frames are the video's own (0-based) whatever the offset."""
    header, *rows = video_inputs["tracks"].read_text().splitlines()
    one_based = tmp_path / "tracks_1.csv"
    shifted = [f"{int(r.split(',', 1)[0]) + 1},{r.split(',', 1)[1]}" for r in rows]
    one_based.write_text("\n".join([header, *shifted]) + "\n")
    plain = _predict(trained_run, video_inputs, tmp_path / "p0", k=2, video_out=False)
    offset = _predict(
        trained_run,
        {**video_inputs, "tracks": one_based},
        tmp_path / "p1",
        k=2,
        video_out=False,
        frame_offset=1,
    )
    text = plain["forecasts"].read_text()
    assert text and offset["forecasts"].read_text() == text
    first_frame = min(int(r.split(",", 1)[0]) for r in rows)
    assert json.loads(text.splitlines()[0])["frame"] >= first_frame + 9  # 10 past frames


def test_predict_names_mismatched_frames(trained_run, video_inputs, tmp_path):
    header, *rows = video_inputs["imu"].read_text().splitlines()
    imu = tmp_path / "short_imu.csv"
    imu.write_text("\n".join([header, *rows[:20]]) + "\n")
    with pytest.raises(DataError, match="no ego odometry for"):
        _predict(trained_run, {**video_inputs, "imu": imu}, tmp_path)
    # a 100 Hz log numbered by its samples: it covers every frame the tracks name, and runs
    # ten times past the video's end
    fast = tmp_path / "fast_imu.csv"
    samples = [
        f"{n},{row.split(',', 1)[1]}" for n, row in enumerate(r for r in rows for _ in range(10))
    ]
    fast.write_text("\n".join([header, *samples]) + "\n")
    with pytest.raises(DataError, match=rf"fast_imu\.csv: frame_id: .* video has {len(rows)} fr"):
        _predict(trained_run, {**video_inputs, "imu": fast}, tmp_path)


def test_an_imu_log_far_from_the_training_data_is_said(trained_run, video_inputs, tmp_path, caplog):
    """A speed log in km/h stays within every bound (an urban 13 m/s reads 47), and the model
    would extrapolate without a word: the channel far from its training data is logged."""
    header, *rows = video_inputs["imu"].read_text().splitlines()
    kmh = tmp_path / "imu_kmh.csv"
    scaled = [f"{f},{float(v) * 3.6:.4f},{w}" for f, v, w in (r.split(",") for r in rows)]
    kmh.write_text("\n".join([header, *scaled]) + "\n")
    said = []
    for imu in (video_inputs["imu"], kmh):
        caplog.clear()
        with caplog.at_level("WARNING", logger="nemo_lab.run.predict"):
            inputs = {**video_inputs, "imu": imu}
            _predict(trained_run, inputs, tmp_path / imu.stem, k=2, video_out=False)
        said.append(caplog.text)
    assert "standard deviations from the model's training data" not in said[0]
    said = said[1]
    assert "imu_kmh.csv: speed_mps: median" in said and "km/h reads 3.6x" in said
    assert "yaw_rate_rps" not in said


def test_count_frames_is_what_read_frames_yields(video_inputs, tmp_path):
    as_frames = write_video_inputs(VIDEO_WORLD, 0, tmp_path / "in", 0.25, as_frames=True)["video"]
    for source in (video_inputs["video"], as_frames):
        frames = sum(1 for _ in read_frames(source))
        assert count_frames(source) == count_frames(source, progress=True) == frames > 50


@pytest.mark.parametrize("fmt", ["torchscript", "onnx"])
def test_export_matches_eager_in_deterministic_mode(trained_run, tmp_path, fmt):
    path = export(trained_run, tmp_path / f"forecaster.{fmt}", fmt)
    eager, t_obs = forecaster(trained_run)
    inputs = example_inputs(t_obs, batch=7)
    with torch.no_grad():
        expected = eager(*inputs)
    if fmt == "torchscript":
        exported = torch.jit.load(str(path))
        with torch.no_grad():
            torch.testing.assert_close(exported(*inputs), expected)
        with pytest.raises(Exception, match=r"box_past must be \(B, 10, 4\)"):
            exported(inputs[0][:, :5], inputs[1][:, :5], inputs[2][:, :5])
    else:
        session = _assert_onnx_matches(path, inputs, expected)
        short = {n: x[:, :5].numpy() for n, x in zip(ONNX_INPUTS, inputs, strict=True)}
        with pytest.raises(Exception, match="invalid dimensions"):
            session.run(None, short)
    # one box convention: the last observed box is the start of the forecast, as x1 y1 x2 y2
    assert expected.shape == (7, 20, 4) and torch.all(expected[..., 2] > expected[..., 0])


ONNX_INPUTS = ("box_past", "flow_past", "ego_past")


def _assert_onnx_matches(path, inputs, expected):
    """The ONNX model at ``path`` gives the eager forecaster's ``expected`` on ``inputs``;
    returns its session."""
    import onnxruntime

    session = onnxruntime.InferenceSession(str(path))
    feed = {n: x.numpy() for n, x in zip(ONNX_INPUTS, inputs, strict=True)}
    np.testing.assert_allclose(session.run(None, feed)[0], expected.numpy(), rtol=1e-4, atol=1e-3)
    return session


def test_a_row_reading_orb_odometry_exports_with_its_three_numbers_a_step(tmp_path):
    """RNN-P (ORB)'s ego stream reads (yaw change, x, z) a step: the export had traced it with
    IMU's two and ended in a RuntimeError traceback."""
    out = tmp_path / "orb"
    run(compose_config("+experiment=rnn_p_orb", "debug=smoke", "logger=csv"), out)
    eager, t_obs = forecaster(out)
    assert eager.ego_width == 3
    inputs = example_inputs(t_obs, batch=5, ego_width=3)
    with torch.no_grad():
        expected = eager(*inputs)
    scripted = torch.jit.load(str(export(out, tmp_path / "orb.pt")))
    with torch.no_grad():
        torch.testing.assert_close(scripted(*inputs), expected)
    with pytest.raises(Exception, match=r"ego_past must be \(B, 10, 3\)"):
        scripted(*inputs[:2], inputs[2][..., :2])
    _assert_onnx_matches(export(out, tmp_path / "orb.onnx", "onnx"), inputs, expected)
    assert "ego_past  (B, 10, 3)  ORB odometry" in interface(out)


@pytest.mark.parametrize("head", ["box.net.components=3", "ego.net.components=3"])
def test_a_mixture_row_exports_to_onnx(tmp_path, head):
    """A mixture head ranks its components by a stable sort, which ONNX cannot express: the
    export had ended in an ``OnnxExporterError`` traceback."""
    out = tmp_path / "mixture"
    run(compose_config("+experiment=rnn_ae", "debug=smoke", "logger=csv", head), out)
    eager, t_obs = forecaster(out)
    inputs = example_inputs(t_obs, batch=5)
    with torch.no_grad():
        expected = eager(*inputs)
    _assert_onnx_matches(export(out, tmp_path / "m.onnx", "onnx"), inputs, expected)


def test_export_never_writes_over_a_trained_model_and_a_failed_one_leaves_nothing(
    trained_run, tmp_path, monkeypatch
):
    """Given the run folder, the file it reads is its final checkpoint: an ``out`` naming that
    file (or any other file but an earlier export) would have been replaced by the export."""
    checkpoints = trained_run / "checkpoints"
    final = checkpoints / "final.ckpt"
    before = final.read_bytes()
    with pytest.raises(DataError, match=r"final\.ckpt: out: is the checkpoint read"):
        export(trained_run, final)
    stage = next(checkpoints.glob("*/last.ckpt"))
    with pytest.raises(DataError, match=r"last\.ckpt: out: an existing file that is no export"):
        export(final, stage)
    assert final.read_bytes() == before
    for fmt, name in (("torchscript", "again.pt"), ("onnx", "again.onnx")):
        # an earlier export of either kind may be replaced
        assert export(trained_run, tmp_path / name, fmt) and export(
            trained_run, tmp_path / name, fmt
        )
        (tmp_path / name).unlink()

    def fail(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(torch.jit, "save", fail)
    with pytest.raises(RuntimeError, match="disk full"):
        export(trained_run, tmp_path / "f.pt")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("fmt", "out", "says"),
    [
        ("onnx", "forecaster.pt", r"forecaster\.pt: out: does not end in \.onnx"),
        ("torchscript", "f.onnx", r"f\.onnx: out: ends in \.onnx"),
        ("torchscript", "exports/", r"exports/: out: ends in a slash"),  # had made a file
    ],
    ids=["onnx into .pt", "torchscript into .onnx", "a folder's path"],
)
def test_export_refuses_an_out_that_names_another_kind_of_file(
    trained_run, tmp_path, fmt, out, says
):
    with pytest.raises(DataError, match=says):
        export(trained_run, f"{tmp_path}/{out}", fmt)
    assert list(tmp_path.iterdir()) == []


def test_predict_and_export_command_lines(tmp_path, capsys):
    assert cli(["predict", "video=v.mp4", "k=three"]) == 2
    assert "bad arguments: k: Value 'three'" in capsys.readouterr().err  # which one: k
    assert cli(["predict", "video_out=maybe"]) == 2
    assert "bad arguments: video_out: " in capsys.readouterr().err
    assert cli(["predict", "ckpt=a", "video=v.mp4", "tracks=t.csv"]) == 2
    assert "missing required setting(s): imu" in capsys.readouterr().err
    assert cli(["export", "ckpt=/nowhere/x.ckpt", f"out={tmp_path / 'f.pt'}"]) == 1
    assert "x.ckpt: ckpt: missing" in capsys.readouterr().err
    assert (
        cli(["predict", "--help"]) == 0 and "example: nemo-lab predict" in capsys.readouterr().out
    )


def test_predict_refuses_a_row_with_an_orb_prior(video_inputs, tmp_path):
    cfg = compose_config("+experiment=rnn_p_orb", "debug=smoke", "logger=csv")
    run(cfg, tmp_path / "orb", experiment="rnn_p_orb")
    with pytest.raises(DataError, match=r"ego\.odometry: this row's ego stream reads ORB"):
        _predict(tmp_path / "orb", video_inputs, tmp_path / "pred")
