"""The one window cutter and the split by video."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nemo_lab.core.errors import ConfigError
from nemo_lab.data.splits import split_folds, split_held_out, split_videos
from nemo_lab.data.windows import WindowSpec, cut_box_windows, cut_ego_windows, window_rows


def test_windows_only_span_consecutive_frames():
    frames = np.array([0, 1, 2, 3, 4, 6, 7, 8, 9, 10, 11])
    rows = window_rows(frames, WindowSpec(2, 2, 1))
    assert [frames[r].tolist() for r in rows] == [
        [0, 1, 2, 3],
        [1, 2, 3, 4],
        [6, 7, 8, 9],
        [7, 8, 9, 10],
        [8, 9, 10, 11],
    ]


def test_stride_grid_does_not_shift_with_gaps():
    frames = np.concatenate([np.arange(0, 10), np.arange(13, 30)])
    rows = window_rows(frames, WindowSpec(2, 3, 4))
    starts = frames[rows[:, 0]]
    assert np.all(starts % 4 == 0) and starts.tolist() == [0, 4, 16, 20, 24]


def test_too_short_gives_no_window():
    assert window_rows(np.arange(29), WindowSpec(10, 20, 1)).shape == (0, 30)


def test_box_windows_carry_the_ego_of_the_same_frames(tiny_recordings):
    spec = WindowSpec(10, 20, 5)
    windows = cut_box_windows(tiny_recordings, range(len(tiny_recordings)), spec)
    assert len(windows) > 0
    for i in range(0, len(windows), 7):
        rec = tiny_recordings[windows.video[i]]
        trk = rec.tracks[windows.track[i]]
        start = windows.start_frame[i]
        at = int(np.flatnonzero(trk.frame_ids == start)[0])
        np.testing.assert_array_equal(windows.boxes[i], trk.boxes[at : at + 30])
        ego_at = int(np.flatnonzero(rec.frame_ids == start)[0])
        np.testing.assert_array_equal(windows.imu[i], rec.ego_imu[ego_at : ego_at + 30])


def test_ego_windows_per_video(tiny_recordings):
    spec = WindowSpec(10, 20, 1)
    windows = cut_ego_windows(tiny_recordings, [0, 2], spec)
    expected = sum(tiny_recordings[i].frame_ids.size - 29 for i in (0, 2))
    assert len(windows) == expected and set(windows.video.tolist()) == {0, 2}


def test_split_is_by_video_disjoint_and_seeded():
    a = split_videos(50, 0.2, 0.2, seed=1)
    b = split_videos(50, 0.2, 0.2, seed=1)
    c = split_videos(50, 0.2, 0.2, seed=2)
    assert a == b and a != c
    assert sorted(a["train"] + a["val"] + a["test"]) == list(range(50))
    assert len(a["test"]) == 10 and len(a["val"]) == 10


def test_a_held_out_kind_of_video_is_the_whole_test_split_and_nothing_else():
    ids = [f"video_{i:04d}_{kind}" for i, kind in enumerate(["left", "right", "straight"] * 7)]
    split = split_held_out(ids, "left", 0.2, seed=0)
    assert split["test"] == [i for i, v in enumerate(ids) if "left" in v]
    assert not {i for name in ("train", "val") for i in split[name]} & set(split["test"])
    assert sorted(split["train"] + split["val"] + split["test"]) == list(range(21))
    assert len(split["val"]) == 3 and split == split_held_out(ids, "left", 0.2, seed=0)
    for bad, says in (("u_turn", "in no video id"), ("video", "leaving 0")):
        with pytest.raises(ConfigError, match=says):
            split_held_out(ids, bad, 0.2, seed=0)


def test_the_synthetic_world_holds_out_a_manoeuvre():
    from nemo_lab.data.loading import load_data
    from tests.conftest import compose_config

    cfg = compose_config(
        "data.split.held_out=left", "data.synthetic.videos=12", "data.synthetic.seed=5"
    )
    splits = load_data(cfg.data).description["splits"]
    assert splits["test"] and all(v.endswith("_left") for v in splits["test"])
    assert not any(v.endswith("_left") for v in splits["train"] + splits["val"])


@pytest.mark.parametrize(
    ("setting", "says"),
    [
        ("data.split.val_fraction=0", r"data\.split\.val_fraction: 0\.0 .*each split holds"),
        ("data.split.test_fraction=0", r"data\.split\.test_fraction: 0\.0"),
        ("data.split.test_fraction=1", r"data\.split\.test_fraction: 1\.0"),
        ("data.split.seed=-1", r"data\.split\.seed: -1"),
    ],
)
def test_split_settings_no_split_can_honour_are_refused_where_data_is_read(setting, says):
    """A fraction of 0 gave the split a video anyway (training on what was asked to be left
    out); a negative seed failed in numpy. The check is where data is read: eval's too."""
    from nemo_lab.data.loading import load_data
    from tests.conftest import compose_config

    cfg = compose_config(setting, "data.synthetic.videos=12", "data.synthetic.seed=5")
    with pytest.raises(ConfigError, match=says):
        load_data(cfg.data)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.integers(0, 3000), min_size=8, max_size=24),
    st.data(),
)
def test_folds_never_test_on_a_development_or_validation_sequence(weights, data):
    """Every fold: its test sequences are neither development nor validation ones, nor in its
    training; the test folds together are every sequence but the development ones."""
    dev = data.draw(st.lists(st.integers(0, len(weights) - 1), max_size=4, unique=True))
    count = data.draw(st.integers(3, len(weights) - len(dev)))
    tested = []
    for index in range(count):
        split = split_folds(weights, count, index, "root", dev)
        test, val, train = set(split["test"]), set(split["val"]), set(split["train"])
        assert not test & (set(dev) | val | train) and not val & train
        assert set(dev) <= train
        tested += split["test"]
    assert sorted(tested) == [i for i in range(len(weights)) if i not in dev]
    if dev:
        own = split_folds(weights, count, "dev", "root", dev)
        assert own["test"] == own["val"] == sorted(dev) and not set(own["train"]) & set(dev)
