"""The synthetic world: deterministic, HEV-I sized, and carrying what the ablations are about."""

from __future__ import annotations

import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np
import pytest
import torch

from nemo_lab.core.geometry import xyxy_to_cxcywh
from nemo_lab.data import loading
from nemo_lab.data.recording import check_recording
from nemo_lab.data.synthetic.config import MANOEUVRES, WorldConfig
from nemo_lab.data.synthetic.generate import generate_world
from nemo_lab.data.windows import WindowSpec, cut_box_windows, cut_ego_windows
from nemo_lab.models.baselines import ConstVelBox
from tests.conftest import TINY_WORLD, compose_config

SPEC = WindowSpec(10, 20, 1)


@pytest.fixture(scope="module")
def world():
    return generate_world(WorldConfig())


def _manoeuvre(rec) -> str:
    return next(m for m in MANOEUVRES if rec.video_id.endswith(m))


def test_same_seed_same_world_other_seed_other_world():
    a, b = generate_world(TINY_WORLD), generate_world(TINY_WORLD)
    c = generate_world(replace(TINY_WORLD, seed=TINY_WORLD.seed + 1))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.ego_imu, y.ego_imu)
        assert [t.track_id for t in x.tracks] == [t.track_id for t in y.tracks]
        for s, t in zip(x.tracks, y.tracks, strict=True):
            np.testing.assert_array_equal(s.boxes, t.boxes)
            np.testing.assert_array_equal(s.flow, t.flow)
    assert not np.array_equal(a[0].ego_imu, c[0].ego_imu[: a[0].ego_imu.shape[0]])


def test_default_world_is_hevi_sized_and_valid(world):
    assert len(world) == 230
    long_tracks = [t for r in world for t in r.tracks if len(t) >= 30]
    assert len(long_tracks) >= 2400
    for rec in world:
        check_recording(rec)
    speeds = np.concatenate([r.ego_imu[:, 0] for r in world])
    assert 15.0 < speeds.max() <= 19.5
    assert {_manoeuvre(r) for r in world} == set(MANOEUVRES)


def test_similar_pasts_have_different_futures(world):
    """Windows whose observed second is alike (RMS speed difference < 0.5 m/s, yaw rate < 0.02
    rad/s) but whose videos end in different manoeuvres, with futures far apart."""
    windows = cut_ego_windows(world, range(len(world)), WindowSpec(10, 20, 5))
    labels = np.array([_manoeuvre(world[v]) for v in windows.video])
    past = windows.imu[:, :10]
    future_heading = windows.imu[:, 10:, 1].sum(1) * 0.1
    future_speed = windows.imu[:, -1, 0]
    pairs = 0
    for i in range(0, len(windows), 3):
        d_speed = np.sqrt(((past[:, :, 0] - past[i, :, 0]) ** 2).mean(1))
        d_yaw = np.sqrt(((past[:, :, 1] - past[i, :, 1]) ** 2).mean(1))
        alike = (d_speed < 0.5) & (d_yaw < 0.02) & (labels != labels[i])
        apart = (np.abs(future_heading - future_heading[i]) > 0.5) | (
            np.abs(future_speed - future_speed[i]) > 4.0
        )
        pairs += int(np.any(alike & apart))
    assert pairs >= 100, pairs


def test_const_vel_box_error_grows_when_the_ego_turns(world):
    windows = cut_box_windows(world, range(len(world)), WindowSpec(10, 20, 3), with_flow=False)
    boxes = torch.as_tensor(windows.boxes)
    forecast = ConstVelBox(20, scaling=False)(boxes[:, :10])
    target = xyxy_to_cxcywh(boxes[:, 10:])
    error = torch.linalg.vector_norm(forecast.values[:, 0, :, :2] - target[..., :2], dim=-1).mean(
        -1
    )
    turn = np.abs(windows.imu[:, 10:, 1].sum(1) * 0.1)
    turning, straight = error[turn > 0.5].mean().item(), error[turn < 0.05].mean().item()
    assert turning > 2.0 * straight, (turning, straight)


def test_orb_odometry_is_worse_than_imu():
    noisy = generate_world(replace(TINY_WORLD, videos=20))
    truth = generate_world(
        replace(TINY_WORLD, videos=20, imu_speed_noise_mps=0.0, imu_yaw_rate_noise_rps=0.0)
    )
    dt = TINY_WORLD.dt
    imu_err, orb_err = [], []
    for n, t in zip(noisy, truth, strict=True):
        true_rate = t.ego_imu[1:, 1]
        imu_err.append(n.ego_imu[1:, 1] - true_rate)
        orb_err.append(n.ego_orb[1:, 0] / dt - true_rate)
    imu_rmse = np.sqrt(np.mean(np.concatenate(imu_err) ** 2))
    orb_rmse = np.sqrt(np.mean(np.concatenate(orb_err) ** 2))
    assert orb_rmse > 3 * imu_rmse, (orb_rmse, imu_rmse)
    # ORB translation is unit length: the speed is not observable from it.
    orb = np.concatenate([r.ego_orb[1:, 1:] for r in noisy])
    np.testing.assert_allclose(np.linalg.norm(orb, axis=1), 1.0, rtol=1e-9)


def test_an_edited_generator_writes_a_new_world_not_the_cached_one(tmp_path, monkeypatch):
    """The world's cache folder is keyed by its settings and by the generator's code: an edit
    of the generator (committed or not) never reads the world the old code wrote."""
    generator = tmp_path / "synthetic"
    shutil.copytree(
        loading.GENERATOR_SOURCE, generator, ignore=shutil.ignore_patterns("__pycache__")
    )
    monkeypatch.setattr(loading, "GENERATOR_SOURCE", generator)
    cfg = loading.data_config(compose_config("experiment=rnn_a").data)
    before = loading.synthetic_root(cfg)
    dynamics = generator / "dynamics.py"
    dynamics.write_text(dynamics.read_text() + "\nTURN_GAIN = 2.0\n")
    assert loading.synthetic_root(cfg) != before
    assert loading.synthetic_root(replace(cfg, synthetic=replace(cfg.synthetic, seed=1))) != before


def test_jobs_that_start_together_generate_the_world_once_and_all_read_it(tmp_path, monkeypatch):
    """Two jobs of a sweep on a fresh machine both find no world: one generates it under the
    lock, the other waits and reads it (both had generated it, and the second one's rename over
    the first's world broke the first job's reading: a file 'missing' mid-read)."""
    base = loading.data_config(compose_config("experiment=rnn_a").data)
    cfg = replace(base, cache_dir=str(tmp_path), synthetic=TINY_WORLD)
    written = []
    real = loading.write_world

    def slow_write(world, root):
        written.append(root)
        time.sleep(0.5)  # a window in which the other job looks for the world
        real(world, root)

    monkeypatch.setattr(loading, "write_world", slow_write)
    with ThreadPoolExecutor(2) as pool:
        reads = list(pool.map(lambda _: loading.load_data(cfg), range(2)))
    assert len(written) == 1
    assert [len(r.recordings) for r in reads] == [TINY_WORLD.videos] * 2
