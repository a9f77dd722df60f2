"""KITTI in both layouts, written by the tests from known motion: the official download (raw
OXTS rows, calib, rendered PNG frames -> flow) and the derived pose files; the fold splitter."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from nemo_lab.core.errors import ConfigError, DataError
from nemo_lab.data.loading import split_recordings
from nemo_lab.data.sources.kitti import KittiConfig, find_layout, read_kitti
from nemo_lab.data.sources.kitti_motion import read_pose_file
from nemo_lab.data.splits import deal_folds, split_folds
from nemo_lab.run.train import run
from tests.cli import run_nemo_lab
from tests.conftest import SHARED_KITTI, compose_config
from tests.kitti_fixtures import integrate, motion, oxts_rows, write_derived, write_official


def test_official_layout_reads_raw_oxts_into_the_known_motion(tmp_path):
    root = write_official(tmp_path / "kitti", {0: 60, 3: 45})
    assert find_layout(root).name == "official"
    assert find_layout(root / "training").name == "official"
    recordings = read_kitti(root, KittiConfig())
    assert [r.video_id for r in recordings] == ["0000", "0003"]
    speed, yaw_rate = motion(60, seed=0)
    rec = recordings[0]
    np.testing.assert_allclose(rec.ego_imu[1:, 0], speed[1:], rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(rec.ego_imu[1:, 1], yaw_rate[1:], rtol=1e-5, atol=1e-5)
    assert not rec.ego_valid[0] and rec.ego_valid[1:].all()
    assert rec.ego_orb is None and not rec.has_flow  # no ORB poses, no images
    assert len(rec.tracks) == 3 and rec.tracks[0].boxes.shape == (60, 4)


def test_both_layouts_give_the_same_odometry_for_one_drive(tmp_path):
    derived = write_derived(tmp_path / "derived", {0: 50})
    official = write_official(tmp_path / "official", {0: 50})
    a = read_kitti(derived, KittiConfig())[0]
    b = read_kitti(official, KittiConfig())[0]
    np.testing.assert_allclose(a.ego_imu, b.ego_imu, rtol=1e-6, atol=1e-4)  # 9 digits in a file
    assert [t.track_id for t in a.tracks] == [t.track_id for t in b.tracks]


@pytest.mark.skipif(not SHARED_KITTI.is_dir(), reason="../shared/data/kitti_tracking absent")
def test_shipped_poses_written_as_raw_oxts_read_back_identically(tmp_path):
    """The official reader against the derived poses we ship: sequence 0004 turned into raw
    OXTS rows (inverse Mercator, Euler angles) gives back the same speed and yaw rate."""
    poses = read_pose_file(SHARED_KITTI / "poses_oxts" / "0004.txt")
    rows = oxts_rows(poses)
    rows[:, 2] = 110.0 + poses[:, 2, 3]  # altitude too: speed is the 3-D step length
    base = tmp_path / "k" / "training"
    for folder in ("label_02", "oxts"):
        (base / folder).mkdir(parents=True)
    (base / "oxts" / "0004.txt").write_text(
        "\n".join(" ".join(f"{v:.15g}" for v in row) for row in rows) + "\n"
    )
    (base / "label_02" / "0004.txt").write_text(
        (SHARED_KITTI / "label_02" / "0004.txt").read_text()
    )
    official = read_kitti(tmp_path / "k", KittiConfig())[0]
    derived = read_kitti(SHARED_KITTI, KittiConfig(), sequences=[4])[0]
    np.testing.assert_allclose(official.ego_imu, derived.ego_imu, rtol=1e-6, atol=2e-4)


def test_official_layout_with_images_gets_cached_flow_and_trains(tmp_path, monkeypatch):
    root = write_official(tmp_path / "kitti", {0: 45, 1: 45, 2: 45, 3: 45}, images=True)
    cache = tmp_path / "cache"
    recordings = read_kitti(root, KittiConfig(), cache_dir=cache)
    assert all(r.has_flow for r in recordings)
    flow = recordings[0].tracks[0].flow
    assert flow.shape == (45, 5, 5, 2) and np.abs(flow[5:]).mean() > 0.5  # the scene moves
    import nemo_lab.data.sources.kitti_flow as kitti_flow

    monkeypatch.setattr(kitti_flow, "track_flow", lambda *a, **k: pytest.fail("recomputed"))
    again = read_kitti(root, KittiConfig(), cache_dir=cache)
    np.testing.assert_array_equal(again[0].tracks[0].flow, flow)
    monkeypatch.undo()
    computed, keyed = [], []  # an edit of the code that computes the flow computes it again
    monkeypatch.setattr(
        kitti_flow, "source_digest", lambda *files: keyed.extend(files) or "edited flow code"
    )
    real = kitti_flow.track_flow
    monkeypatch.setattr(
        kitti_flow, "track_flow", lambda *a, **k: computed.append(1) or real(*a, **k)
    )
    recomputed = read_kitti(root, KittiConfig(), cache_dir=cache, sequences=[0])
    assert computed
    assert {p.name for p in keyed} == {"kitti_flow.py", "frames.py", "video.py"}  # reading too
    np.testing.assert_array_equal(recomputed[0].tracks[0].flow, flow)
    monkeypatch.undo()
    cfg = compose_config(
        "experiment=rnn_p_imu",
        "data=kitti",
        f"data.root={root}",
        "data.folds={count:3,index:0,dev:[]}",  # four sequences in this folder
        f"paths.cache_dir={cache}",
        "debug=smoke",
        "logger=csv",
    )
    payload = run(cfg, tmp_path / "run", experiment="rnn_p_imu")
    assert payload["box"]["flow"] is True and np.isfinite(payload["box"]["ade_px"])


def test_layout_problems_are_named(tmp_path):
    with pytest.raises(DataError, match="no label_02/"):
        find_layout(tmp_path)
    root = write_official(tmp_path / "k", {0: 40})
    with pytest.raises(DataError, match="poses_oxts: missing"):
        find_layout(root, "derived")
    (root / "training" / "calib" / "0000.txt").write_text("P0: 1 2 3\n")
    with pytest.raises(DataError, match=r"0000\.txt: P2: missing"):
        read_kitti(root, KittiConfig())
    (root / "training" / "calib" / "0000.txt").unlink()
    (root / "training" / "oxts" / "0000.txt").write_text("1 2 3\n")
    with pytest.raises(DataError, match=r"oxts/0000\.txt:1: oxts: 3 numbers \(expected 30\)"):
        read_kitti(root, KittiConfig())


@pytest.mark.parametrize(
    ("experiment", "sequences", "args", "says"),
    [
        # a ValueError traceback had named no data
        (
            "ego/rnn_a",
            {0: 40, 1: 40},
            ["data.folds=null"],
            "videos: 2 (expected at least 3 videos: one",
        ),
        # one sequence without ORB poses had been "the data has no visual (ORB) odometry"
        (
            "rnn_p_orb",
            {0: 40, 1: 40, 2: 40},
            ["data.sequences={train:[0],val:[1],test:[2]}"],
            "ego.odometry: orb, but 1 of 3 videos have no visual (ORB) odometry (0002)",
        ),
    ],
)
def test_data_too_small_or_partly_without_orb_is_one_line_naming_it(
    tmp_path, experiment, sequences, args, says
):
    root = write_derived(tmp_path / "kitti", sequences)
    (root / "poses_orbslam3" / "0002.txt").unlink(missing_ok=True)
    proc = run_nemo_lab(
        f"experiment={experiment}",
        "data=kitti",
        f"data.root={root}",
        *args,
        "debug=smoke",
        f"paths.cache_dir={tmp_path / 'cache'}",
        f"hydra.run.dir={tmp_path / 'run'}",
    )
    assert proc.returncode == 1 and f"{root}: {says}" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "run").exists()


def test_folds_never_put_a_sequence_in_two_roles_and_test_each_once():
    weights = [3000, 2900, 400, 12, 1200, 800, 70, 5, 2200, 1500, 640, 0, 330, 90, 1000, 2600, 80]
    for count in (3, 4, 5):
        tested = []
        for index in range(count):
            split = split_folds(weights, count, index, "root")
            roles = [set(split[k]) for k in ("train", "val", "test")]
            assert not (roles[0] & roles[1]) and not (roles[0] & roles[2])
            assert not (roles[1] & roles[2])
            assert set().union(*roles) == set(range(len(weights)))
            tested += split["test"]
        assert sorted(tested) == list(range(len(weights)))
        loads = [sum(weights[i] for i in fold) for fold in deal_folds(weights, count)]
        assert max(loads) - min(loads) <= max(weights)  # balanced up to one sequence
    with pytest.raises(DataError, match=r"data\.folds\.count"):
        split_folds(weights[:2], 3, 0, "root")
    with pytest.raises(DataError, match=r"data\.folds\.index"):
        split_folds(weights, 3, 3, "root")
    with pytest.raises(DataError, match=r"data\.folds\.dev: 2 left to deal .*expected at least 3"):
        split_folds(weights, 3, 0, "root", dev=range(len(weights) - 2))


@pytest.mark.parametrize(
    ("sequences", "says"),
    [
        ("{train:[0,1],val:[2],test:[2]}", r"data\.sequences\.test: \[2\] also in val"),
        # a sequence listed twice had its windows counted twice in the test's mean
        ("{train:[0,1],val:[2],test:[3,3]}", r"data\.sequences\.test: \[3\] given twice"),
        ("{train:[0,0,1],val:[2],test:[3]}", r"data\.sequences\.train: \[0\] given twice"),
    ],
    ids=["in two splits", "twice in test", "twice in train"],
)
def test_explicit_sequences_must_be_disjoint_and_each_given_once(tmp_path, sequences, says):
    root = write_derived(tmp_path / "k", {i: 40 for i in range(4)})
    cfg = compose_config(
        "experiment=const_vel",
        "data=kitti",
        f"data.root={root}",
        "data.folds=null",
        f"data.sequences={sequences}",
    )
    with pytest.raises(DataError, match=says):
        run(cfg, tmp_path / "run")


def _seven_sequences(tmp_path):
    return read_kitti(write_derived(tmp_path / "k", {i: 40 for i in range(7)}), KittiConfig())


def test_a_sequence_is_its_number_or_its_kitti_file_name(tmp_path):
    """KITTI names a sequence ``'0003'``: that is sequence 3 (it had been "not found" among the
    present sequences: a string never equals a number)."""
    recordings = _seven_sequences(tmp_path)
    named, numbered = (
        compose_config("data=kitti", "data.folds=null", f"data.sequences={node}").data
        for node in (
            "{train:['0000','0001'],val:['0002'],test:['0003']}",
            "{train:[0,1],val:[2],test:[3]}",
        )
    )
    expected = {"train": [0, 1], "val": [2], "test": [3]}
    assert split_recordings(recordings, named, "root") == expected
    assert split_recordings(recordings, numbered, "root") == expected
    dev = compose_config("data=kitti", "data.folds={count:3,index:0,dev:['0006']}").data
    assert 6 in split_recordings(recordings, dev, "root")["train"]


@pytest.mark.parametrize(
    ("node", "says"),
    [
        # true == 1 in Python: it had been sequence 1
        ("data.sequences={train:[true],val:[2],test:[3]}", r"sequences\.train: \[True\] \(exp"),
        ("data.sequences={train:[0],val:[1.5],test:[3]}", r"sequences\.val: \[1\.5\] \(exp"),
        ("data.sequences={train:[0],val:[2],test:['d_3']}", r"sequences\.test: 'd_3' \(exp"),
        ("data.sequences={train:[-1],val:[2],test:[3]}", r"sequences\.train: -1 \(expected seq"),
        ("data.folds={count:3,index:0,dev:['x']}", r"data\.folds\.dev: 'x' \(expected seq"),
        # each of these had ended in a TypeError traceback
        ("data.folds={count:'4',index:0}", r"data\.folds\.count: '4' \(expected an integer\)"),
        ("data.folds={count:3.5,index:0}", r"data\.folds\.count: 3\.5 \(expected an integer\)"),
        ("data.folds={count:4,index:0,dev:5}", r"data\.folds\.dev: 5 \(expected a list"),
        ("data.sequences={train:0,val:[1],test:[2]}", r"sequences\.train: 0 \(expected a list"),
        ("data.sequences={train:[0],val:[1],tests:[2]}", r"sequences\.tests: not an argument"),
    ],
)
def test_a_split_setting_that_is_no_sequence_or_of_another_type_is_refused(tmp_path, node, says):
    other = [] if "folds" in node else ["data.folds=null"]
    cfg = compose_config("data=kitti", *other, node).data
    with pytest.raises(ConfigError, match=r"^config: (data\.)?" + says):
        split_recordings(_seven_sequences(tmp_path), cfg, "root")


def test_two_videos_that_are_one_sequence_number_are_refused(tmp_path, tiny_recordings):
    """A folder holding videos ``1`` and ``0001``: a split by number had taken the later."""
    one, two, *_ = tiny_recordings
    recordings = (replace(one, video_id="1"), replace(two, video_id="0001"))
    cfg = compose_config("data.sequences={train:[1],val:[1],test:[1]}").data
    with pytest.raises(DataError, match=r"root: videos: '1' and '0001' are both sequence 1"):
        split_recordings(recordings, cfg, "root")


def test_integrate_matches_its_own_differences():
    speed, yaw_rate = motion(30)
    poses = integrate(speed, yaw_rate)
    steps = np.linalg.norm(np.diff(poses[:, :2, 3], axis=0), axis=1) / 0.1
    np.testing.assert_allclose(steps, speed[1:], rtol=1e-9)
