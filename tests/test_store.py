"""The on-disk layout: round trip, and every kind of bad input named by file and field."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from nemo_lab.cli.main import main as cli
from nemo_lab.core.errors import DataError
from nemo_lab.data.recording import Recording, Track, check_recording
from nemo_lab.data.sources.store import read_dataset, write_dataset


def _small_recording() -> Recording:
    frames = np.arange(40)
    boxes = np.column_stack(
        [100 + frames, 200 + 0 * frames, 150 + frames, 260 + 0 * frames]
    ).astype(float)
    track = Track("t0", frames[5:], boxes[5:], np.zeros((35, 5, 5, 2), np.float32))
    return Recording("v0", frames, np.ones((40, 2)), np.zeros((40, 3)), (640, 480), 0.1, (track,))


def test_round_trip_preserves_every_array(tmp_path, tiny_recordings):
    root = write_dataset(tmp_path / "ds", tiny_recordings, generator={"seed": 3})
    back = read_dataset(root)
    assert [r.video_id for r in back.recordings] == sorted(r.video_id for r in tiny_recordings)
    original = {r.video_id: r for r in tiny_recordings}
    for rec in back.recordings:
        src = original[rec.video_id]
        np.testing.assert_array_equal(rec.ego_imu, src.ego_imu)
        np.testing.assert_array_equal(rec.ego_orb, src.ego_orb)
        by_id = {t.track_id: t for t in src.tracks}
        assert len(rec.tracks) == len(src.tracks)
        for trk in rec.tracks:
            np.testing.assert_array_equal(trk.boxes, by_id[trk.track_id].boxes)
            np.testing.assert_array_equal(trk.flow, by_id[trk.track_id].flow)
    manifest = json.loads((root / "manifest.json").read_text())
    assert manifest["counts"]["videos"] == len(tiny_recordings)
    assert manifest["generator"] == {"seed": 3}


def _corrupt(tmp_path: Path, change) -> Path:
    root = write_dataset(tmp_path / "ds", [_small_recording()])
    change(root)
    return root


def _rewrite_track(**arrays):
    def change(root: Path) -> None:
        path = root / "v0" / "tracks" / "t0.npz"
        with np.load(path) as data:
            current = {k: data[k] for k in data.files}
        current.update(arrays)
        current = {k: v for k, v in current.items() if v is not None}
        np.savez(path, **current)

    return change


def _rewrite_ego(**arrays):
    def change(root: Path) -> None:
        path = root / "v0" / "ego.npz"
        with np.load(path) as data:
            current = {k: data[k] for k in data.files}
        current.update(arrays)
        np.savez(path, **current)

    return change


base = _small_recording()
nan_boxes = base.tracks[0].boxes.copy()
nan_boxes[3, 1] = np.nan
flipped = base.tracks[0].boxes.copy()
flipped[4, 2] = flipped[4, 0] - 1
dup_frames = base.tracks[0].frame_ids.copy()
dup_frames[6] = dup_frames[5]
nan_imu = base.ego_imu.copy()
nan_imu[2, 0] = np.inf
nan_orb = base.ego_orb.copy()
nan_orb[1, 2] = np.nan
nan_flow = base.tracks[0].flow.copy()
nan_flow[0, 1, 1, 0] = np.nan

BAD_INPUTS = {
    "nan box": (_rewrite_track(bbox=nan_boxes), "t0.npz", "bbox", "non-finite"),
    "x2 <= x1": (_rewrite_track(bbox=flipped), "t0.npz", "bbox", "x2 > x1"),
    "duplicated frame id": (
        _rewrite_track(frame_id=dup_frames),
        "t0.npz",
        "frame_id",
        "increasing",
    ),
    "decreasing frame ids": (
        _rewrite_track(frame_id=dup_frames[::-1].copy()),
        "t0.npz",
        "frame_id",
        "increasing",
    ),
    "box length disagrees": (
        _rewrite_track(bbox=base.tracks[0].boxes[:-1]),
        "t0.npz",
        "bbox",
        "shape",
    ),
    # boxes of [0, 1] coordinates read as pixels had been a track at the image's corner
    "normalised boxes": (
        _rewrite_track(bbox=base.tracks[0].boxes / 4000),
        "t0.npz",
        "bbox",
        "normalised coordinates",
    ),
    "flow wrong shape": (_rewrite_track(flow=np.zeros((35, 4, 4, 2))), "t0.npz", "flow", "shape"),
    "nan flow": (_rewrite_track(flow=nan_flow), "t0.npz", "flow", "non-finite"),
    "inf imu": (_rewrite_ego(imu=nan_imu), "ego.npz", "imu", "non-finite"),
    "nan orb": (_rewrite_ego(orb=nan_orb), "ego.npz", "orb", "non-finite"),
    "imu shorter than frames": (_rewrite_ego(imu=base.ego_imu[:30]), "ego.npz", "imu", "shape"),
    "track beyond the video": (
        _rewrite_track(frame_id=base.tracks[0].frame_ids + 10),
        "t0.npz",
        "frame_id",
        "no ego odometry",
    ),
    "truncated npz": (
        lambda root: (root / "v0/tracks/t0.npz").write_bytes(
            (root / "v0/tracks/t0.npz").read_bytes()[:100]
        ),
        "t0.npz",
        "file",
        "truncated",
    ),
    "missing key": (_rewrite_track(bbox=None), "t0.npz", "bbox", "missing"),
    "corrupt manifest": (
        lambda root: (root / "manifest.json").write_text("{not json"),
        "manifest.json",
        "file",
        "JSON",
    ),
    # every run records it in metrics.json, whose reader (the report) then refused the run
    "a generator that is no mapping": (
        lambda root: (root / "manifest.json").write_text(
            json.dumps({**json.loads((root / "manifest.json").read_text()), "generator": "v2"})
        ),
        "manifest.json",
        "generator",
        "'v2'",
    ),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_is_rejected_naming_file_and_field(tmp_path, case, capsys):
    change, file_name, field, problem = BAD_INPUTS[case]
    root = _corrupt(tmp_path, change)
    with pytest.raises(DataError) as err:
        read_dataset(root)
    message = str(err.value)
    assert file_name in message and f": {field}:" in message and problem in message, message
    assert cli(["data", "validate", f"root={root}"]) == 1
    assert file_name in capsys.readouterr().err


def test_missing_root_and_empty_folder(tmp_path):
    with pytest.raises(DataError, match="no such folder"):
        read_dataset(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match=r"manifest\.json: file: missing"):
        read_dataset(tmp_path / "empty")


def _layouts(root: Path) -> dict[str, Path]:
    """The marker files of each layout a reader knows, nothing else in them."""
    folders = {"folder": root / "ours", "kitti": root / "kitti", "hevi": root / "hevi"}
    (folders["folder"] / "v0").mkdir(parents=True)
    (folders["folder"] / "manifest.json").write_text("{}")
    for name in ("label_02", "poses_oxts"):
        (folders["kitti"] / name).mkdir(parents=True)
    (folders["hevi"] / "v0" / "tracks").mkdir(parents=True)
    (folders["hevi"] / "v0" / "imu.csv").write_text("frame_id,speed_mps,yaw_rate_rps\n")
    return folders


# (reader, the folder given, the layout and root the refusal names): another layout, or the
# reader's own one level off (a video's folder, KITTI's label_02/ given as the root)
MISPLACED = [
    ("folder", ("kitti", ""), "kitti"),
    ("folder", ("hevi", ""), "hevi"),
    ("folder", ("folder", "v0"), "folder"),
    ("kitti", ("folder", ""), "folder"),
    ("kitti", ("kitti", "label_02"), "kitti"),
    ("kitti", ("hevi", ""), "hevi"),
    ("hevi", ("kitti", ""), "kitti"),
    ("hevi", ("folder", ""), "folder"),
    ("hevi", ("hevi", "v0"), "hevi"),
]


@pytest.mark.parametrize(("reader", "given", "layout"), MISPLACED)
def test_a_folder_of_another_layout_is_refused_naming_the_data_that_reads_it(
    tmp_path, reader, given, layout
):
    from nemo_lab.data.loading import SOURCES
    from nemo_lab.data.sources.hevi import HeviConfig, read_hevi
    from nemo_lab.data.sources.kitti import find_layout
    from nemo_lab.data.sources.layouts import LAYOUTS

    assert set(LAYOUTS) <= set(SOURCES)  # each layout's hint names a data= that exists

    readers = {
        "folder": read_dataset,
        "kitti": find_layout,
        "hevi": lambda r: read_hevi(r, HeviConfig()),
    }
    folders = _layouts(tmp_path)
    root = folders[given[0]] / given[1]
    with pytest.raises(DataError) as refused:
        readers[reader](root)
    assert f"data={layout} data.root={folders[layout]})" in str(refused.value)
    (tmp_path / "plain" / "sub").mkdir(parents=True)
    with pytest.raises(DataError) as refused:
        readers[reader](tmp_path / "plain")
    assert "looks like" not in str(refused.value)


def test_drop_policy_counts_bad_tracks_instead_of_failing(tmp_path):
    rec = _small_recording()
    good = replace(rec.tracks[0], track_id="t1")
    root = write_dataset(tmp_path / "ds", [replace(rec, tracks=(rec.tracks[0], good))])
    _rewrite_track(bbox=flipped)(root)
    dataset = read_dataset(root, drop_bad_tracks=True)
    assert [t.track_id for t in dataset.recordings[0].tracks] == ["t1"]
    assert len(dataset.dropped) == 1 and "t0.npz: bbox" in dataset.dropped[0]


def test_check_recording_rejects_bad_dt_and_image_size():
    with pytest.raises(DataError, match="dt"):
        check_recording(replace(_small_recording(), dt=0.0))
    with pytest.raises(DataError, match="image_size"):
        check_recording(replace(_small_recording(), image_size=(0, 480)))


def test_validate_prints_summary(tmp_path, tiny_recordings, capsys):
    root = write_dataset(tmp_path / "ds", tiny_recordings)
    assert cli(["data", "validate", f"root={root}"]) == 0
    out = capsys.readouterr().out
    assert "videos        6" in out and "box_windows" in out


@pytest.mark.parametrize(
    ("setting", "says"),
    [
        ("t_obs=0", "t_obs: 0 (expected >= 2"),
        ("t_pred=-1", "t_pred: -1"),
        ("stride=0", "stride: 0"),
    ],
)
def test_validate_refuses_windows_no_dataset_can_have(
    tmp_path, tiny_recordings, capsys, setting, says
):
    """Before: t_obs=0 or t_pred=-1 counted windows of a meaningless length, and stride=0 divided
    by zero (a numpy warning), each printed as a valid dataset's summary."""
    root = write_dataset(tmp_path / "ds", tiny_recordings)
    assert cli(["data", "validate", f"root={root}", setting]) == 1
    captured = capsys.readouterr()
    assert says in captured.err and "valid dataset" not in captured.out


def test_dataset_without_any_window_is_a_clear_error(tmp_path):
    """Every track shorter than t_obs + t_pred = 30 frames: nothing to train on."""
    from nemo_lab.run.train import run
    from tests.conftest import compose_config

    recs = []
    for v in range(4):
        rec = _small_recording()
        short = replace(
            rec.tracks[0],
            frame_ids=rec.tracks[0].frame_ids[:20],
            boxes=rec.tracks[0].boxes[:20],
            flow=rec.tracks[0].flow[:20],
        )
        recs.append(replace(rec, video_id=f"v{v}", tracks=(short,)))
    root = write_dataset(tmp_path / "short", recs)
    cfg = compose_config(
        "data=folder",
        f"data.root={root}",
        "+experiment=rnn_np",
        "debug=smoke",
        "data.split.val_fraction=0.25",
        "data.split.test_fraction=0.25",
    )
    with pytest.raises(DataError, match=r"train split: no box window of 30 consecutive frames"):
        run(cfg, tmp_path / "run")
