"""Real-data adapters: KITTI tracking (skips without ../shared) and an HEV-I style folder."""

from __future__ import annotations

import pickle
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from nemo_lab.cli.main import main as cli
from nemo_lab.core.errors import DataError
from nemo_lab.core.geometry import path_from_speed_yaw_rate, xyxy_to_cxcywh
from nemo_lab.data.sources.hevi import read_hevi
from nemo_lab.data.sources.kitti import KittiConfig, read_kitti
from nemo_lab.data.sources.store import read_dataset
from nemo_lab.data.windows import WindowSpec, cut_box_windows, cut_ego_windows
from nemo_lab.metrics import BestOfK, Scored
from nemo_lab.models.baselines import ConstVelBox, ConstVelEgo
from nemo_lab.run.train import run
from tests.conftest import SHARED_KITTI, compose_config

needs_kitti = pytest.mark.skipif(
    not SHARED_KITTI.is_dir(), reason="../shared/data/kitti_tracking absent"
)
KITTI_CFG = KittiConfig()


@needs_kitti
def test_kitti_const_vel_reproduces_the_reference_figures():
    """The data README's figures: every window with stride 1 over sequences 0000-0017."""
    recs = read_kitti(SHARED_KITTI, KITTI_CFG)
    spec = WindowSpec(10, 20, 1)
    ego = cut_ego_windows(recs, range(len(recs)), spec)
    imu = torch.as_tensor(ego.imu)
    pred = ConstVelEgo(20)(imu[:, :10]).values
    path = lambda x: path_from_speed_yaw_rate(x[..., 0], x[..., 1], 0.1)  # noqa: E731
    metric = BestOfK()
    metric.update(Scored(path(pred), path(imu[:, 10:])))
    out = metric.compute()
    assert len(ego) == 5233
    assert round(out["ade"].item(), 3) == 0.578 and round(out["fde"].item(), 3) == 1.350
    boxes = torch.as_tensor(cut_box_windows(recs, range(len(recs)), spec, with_flow=False).boxes)
    assert boxes.shape[0] == 10224
    target = xyxy_to_cxcywh(boxes[:, 10:])
    for scaling, fiou in ((False, 0.3135), (True, 0.3427)):
        values = ConstVelBox(20, scaling)(boxes[:, :10]).values
        metric = BestOfK(with_iou=True)
        metric.update(Scored(values[..., :2], target[..., :2], boxes=values, target_boxes=target))
        out = metric.compute()
        assert round(out["ade"].item(), 2) == 29.16 and round(out["fde"].item(), 2) == 77.24
        assert round(out["fiou"].item(), 4) == fiou


@needs_kitti
def test_kitti_orb_agrees_with_oxts_and_conversion_validates(tmp_path, capsys):
    recs = read_kitti(SHARED_KITTI, KITTI_CFG, sequences=[0, 4])
    yaw_orb = np.concatenate([r.ego_orb[1:, 0] for r in recs]) / 0.1
    yaw_imu = np.concatenate([r.ego_imu[1:, 1] for r in recs])
    assert np.corrcoef(yaw_orb, yaw_imu)[0, 1] > 0.95
    out = tmp_path / "kitti"
    assert cli(["data", "kitti", f"root={SHARED_KITTI}", f"out={out}", "sequences=[0,4]"]) == 0
    assert cli(["data", "validate", f"root={out}"]) == 0
    back = read_dataset(out)
    np.testing.assert_array_equal(back.recordings[0].ego_imu, recs[0].ego_imu)
    assert not back.has_flow


@needs_kitti
def test_kitti_missing_sequence_is_a_clear_error(tmp_path):
    cfg = compose_config(
        "data=kitti",
        f"data.root={SHARED_KITTI}",
        "data.sequences={train:[0],val:[1],test:[99]}",
        "+experiment=const_vel",
    )
    with pytest.raises(DataError, match=r"data\.sequences\.test.*\[99\] not found"):
        run(cfg, tmp_path / "run")
    assert not (tmp_path / "run" / "run.json").exists()  # nothing ran: the folder holds no run


def _write_hevi(root, videos=3, frames=60, tracks=3, seed=0):
    rng = np.random.default_rng(seed)
    for v in range(videos):
        vdir = root / f"video{v:02d}"
        (vdir / "tracks").mkdir(parents=True)
        speed = 8 + rng.normal(0, 0.1, frames)
        yaw_rate = rng.normal(0, 0.02, frames)
        lines = ["frame_id,speed_mps,yaw_rate_rps"]
        lines += [f"{f},{speed[f]:.4f},{yaw_rate[f]:.5f}" for f in range(frames)]
        (vdir / "imu.csv").write_text("\n".join(lines) + "\n")
        yaw = np.cumsum(yaw_rate * 0.1)
        pose = np.column_stack([yaw, np.cumsum(-np.sin(yaw)), np.cumsum(np.cos(yaw))])
        for t in range(tracks):
            start = int(rng.integers(0, 10))
            ids = np.arange(start, frames - int(rng.integers(0, 10)))
            cx = 0.5 + 0.002 * (ids - start) * (t - 1)
            bbox = np.column_stack(
                [cx, np.full(ids.size, 0.55), np.full(ids.size, 0.1), np.full(ids.size, 0.08)]
            )
            payload = {
                "frame_id": ids,
                "bbox": bbox,
                "flow": rng.normal(0, 1, (ids.size, 5, 5, 2)).astype(np.float32),
                "ego_motion": pose[ids],
            }
            (vdir / "tracks" / f"{t:03d}.pkl").write_bytes(pickle.dumps(payload))


def test_hevi_folder_reads_and_trains_one_smoke_epoch(tmp_path):
    _write_hevi(tmp_path / "hevi")
    recs = read_hevi(tmp_path / "hevi", SimpleNamespace(image_width=1280, image_height=640, dt=0.1))
    assert len(recs) == 3 and all(r.has_flow for r in recs)
    first = recs[0].tracks[0]
    assert np.all(first.boxes[:, 2] > first.boxes[:, 0])
    np.testing.assert_allclose((first.boxes[0, 0] + first.boxes[0, 2]) / 2, 0.5 * 1280)
    cfg = compose_config(
        "data=hevi",
        f"data.root={tmp_path / 'hevi'}",
        "+experiment=rnn_ae",
        "debug=smoke",
        "logger=csv",
        "data.box_stride=1",
        "data.split.val_fraction=0.34",
        "data.split.test_fraction=0.34",
    )
    payload = run(cfg, tmp_path / "run", experiment="rnn_ae")
    assert payload["data"]["source"] == "hevi" and payload["box"]["flow"] is True
    assert np.isfinite(payload["box"]["ade_px"]) and np.isfinite(payload["ego"]["ade_m"])


def _hevi_video_with_tracks(root, poses: dict[str, np.ndarray], spans: dict[str, range]):
    vdir = root / "video00"
    (vdir / "tracks").mkdir(parents=True, exist_ok=True)
    frames = max(span.stop for span in spans.values())
    rows = [f"{f},8.0,0.01" for f in range(frames)]
    (vdir / "imu.csv").write_text("frame_id,speed_mps,yaw_rate_rps\n" + "\n".join(rows) + "\n")
    for name, span in spans.items():
        ids = np.arange(span.start, span.stop)
        bbox = np.tile([0.5, 0.55, 0.1, 0.08], (ids.size, 1))
        payload = {"frame_id": ids, "bbox": bbox, "ego_motion": poses[name]}
        (vdir / "tracks" / f"{name}.pkl").write_bytes(pickle.dumps(payload))


def test_hevi_orb_steps_do_not_depend_on_where_each_tracks_poses_start(tmp_path, caplog):
    """The reader had put every track's poses into one array (the last track read winning at a
    shared frame) and differenced that: where one track's poses gave way to another's whose
    poses start elsewhere, the step was the jump between their origins. Each track is now
    differenced over its own frames (as the FOL code does); tracks that disagree are logged."""
    yaw = np.cumsum(np.full(60, 0.02))
    pose = np.column_stack([yaw, np.cumsum(-np.sin(yaw)), np.cumsum(np.cos(yaw))])
    spans = {"a": range(0, 40), "b": range(30, 60)}
    cfg = SimpleNamespace(image_width=1280, image_height=640, dt=0.1)
    shared = {name: pose[span.start : span.stop] for name, span in spans.items()}
    _hevi_video_with_tracks(tmp_path / "shared", shared, spans)
    expected = read_hevi(tmp_path / "shared", cfg)[0].ego_orb
    yaw0, origin = pose[30, 0], pose[30, 1:]
    turn = np.array([[np.cos(yaw0), -np.sin(yaw0)], [np.sin(yaw0), np.cos(yaw0)]])
    own = pose[30:60].copy()  # track b's poses relative to its first frame
    own[:, 0] -= yaw0
    own[:, 1:] = (pose[30:60, 1:] - origin) @ turn.T
    _hevi_video_with_tracks(tmp_path / "own", {"a": shared["a"], "b": own}, spans)
    with caplog.at_level("WARNING"):
        orb = read_hevi(tmp_path / "own", cfg)[0].ego_orb
    np.testing.assert_allclose(orb, expected, atol=1e-9)
    np.testing.assert_allclose(orb[1:, 0], 0.02, atol=1e-9)  # every frame but the first
    assert "disagree" not in caplog.text
    wrong = {"a": shared["a"], "b": shared["b"] * [2.0, 1.0, 1.0]}  # b turns twice as fast
    _hevi_video_with_tracks(tmp_path / "wrong", wrong, spans)
    with caplog.at_level("WARNING"):
        orb = read_hevi(tmp_path / "wrong", cfg)[0].ego_orb
    assert "tracks a and b disagree on the ORB step at frame" in caplog.text
    np.testing.assert_allclose(orb[31:40, 0], 0.02, atol=1e-9)  # a's, the first in name order


def test_hevi_bad_imu_csv_names_file_and_line(tmp_path):
    _write_hevi(tmp_path / "hevi", videos=1)
    csv = tmp_path / "hevi" / "video00" / "imu.csv"
    lines = csv.read_text().splitlines()
    lines[5] = "4,nan,0.0"
    csv.write_text("\n".join(lines) + "\n")
    with pytest.raises(
        DataError, match=r"imu\.csv:6: speed_mps: .nan. \(expected a finite number\)"
    ):
        read_hevi(tmp_path / "hevi", SimpleNamespace(image_width=1280, image_height=640, dt=0.1))


def test_hevi_truncated_csv_row_and_missing_root(tmp_path):
    _write_hevi(tmp_path / "hevi", videos=1)
    csv = tmp_path / "hevi" / "video00" / "imu.csv"
    lines = csv.read_text().splitlines()
    csv.write_text("\n".join([*lines[:-1], lines[-1][: lines[-1].rindex(",")]]))  # cut last row
    cfg = SimpleNamespace(image_width=1280, image_height=640, dt=0.1)
    with pytest.raises(DataError, match=r"imu\.csv:\d+: row: 2 fields"):
        read_hevi(tmp_path / "hevi", cfg)
    with pytest.raises(DataError, match="no such folder"):
        read_hevi(tmp_path / "nowhere", cfg)


def test_hevi_pickle_that_runs_code_is_refused(tmp_path):
    import os

    class Exploit:
        def __reduce__(self):
            return (os.system, (f"touch {tmp_path / 'pwned'}",))

    _write_hevi(tmp_path / "hevi", videos=1)
    evil = tmp_path / "hevi" / "video00" / "tracks" / "000.pkl"
    evil.write_bytes(pickle.dumps({"frame_id": np.arange(3), "bbox": Exploit()}))
    cfg = SimpleNamespace(image_width=1280, image_height=640, dt=0.1)
    with pytest.raises(DataError, match=r"000\.pkl: pickle: refused to load global"):
        read_hevi(tmp_path / "hevi", cfg)
    assert not (tmp_path / "pwned").exists()
