"""The fitted baselines against numpy on hand-made cases: the ridge solution, ridge boxes on
exactly linear motion (and a static track, which no intercept can push), ridge ego, and the
constant-velocity Kalman filter's forecast mean and variance."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from nemo_lab.core.geometry import cxcywh_to_xyxy
from nemo_lab.data.batch import Batch
from nemo_lab.models.baselines import constant_velocity
from nemo_lab.models.fitted import KalmanBox, RidgeBox, RidgeEgo, _kalman_forecast, ridge

T_OBS, T_PRED, IMAGE = 10, 20, (1242, 375)


def test_ridge_is_the_closed_form_numpy_gives():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 6)) * [1, 10, 100, 0.1, 1, 5]
    y = x @ rng.normal(size=(6, 3)) + rng.normal(size=(200, 3))
    penalty = 0.3
    weight, scale = ridge(torch.tensor(x), torch.tensor(y), penalty)
    rms = np.sqrt((x**2).mean(0))
    xs = x / rms
    expected = np.linalg.solve(xs.T @ xs + penalty * len(x) * np.eye(6), xs.T @ y)
    np.testing.assert_allclose(scale.numpy(), rms, rtol=1e-12)
    np.testing.assert_allclose(weight.numpy(), expected, rtol=1e-9, atol=1e-12)


def _linear_tracks(n: int, seed: int) -> SimpleNamespace:
    """Boxes whose centre and size change by a constant step each frame (per track)."""
    rng = np.random.default_rng(seed)
    frames = np.arange(T_OBS + T_PRED)[None, :, None]
    start = np.column_stack(
        [rng.uniform(200, 1000, n), rng.uniform(100, 250, n), rng.uniform(30, 80, n)]
    )
    start = np.column_stack([start, start[:, 2] * 0.6])
    step = np.column_stack([rng.normal(0, 4, n), rng.normal(0, 1, n), rng.normal(0, 0.5, n)])
    step = np.column_stack([step, step[:, 2] * 0.6])
    boxes = cxcywh_to_xyxy(torch.tensor(start[:, None] + step[:, None] * frames))
    return SimpleNamespace(box_past=boxes[:, :T_OBS], box_future=boxes[:, T_OBS:])


def test_ridge_boxes_learn_linear_motion_and_leave_a_static_track_static():
    model = RidgeBox(T_OBS, T_PRED, IMAGE)
    model.fit(_linear_tracks(300, 1), _linear_tracks(100, 2))
    test = _linear_tracks(50, 3)
    got = model(test.box_past).values[:, 0].double()
    expected = constant_velocity(test.box_past.double(), T_PRED, scaling=True)
    assert (got - expected).abs().max() < 0.05  # px: exactly linear motion is in the model
    still = cxcywh_to_xyxy(torch.tensor([[600.0, 180.0, 50.0, 30.0]]).expand(T_OBS, 4))[None]
    static = model(still).values[0, 0].double()
    assert (static - torch.tensor([600.0, 180.0, 50.0, 30.0])).abs().max() < 1e-6


def test_ridge_ego_recovers_a_linear_speed_profile():
    rng = np.random.default_rng(4)
    n, steps = 400, np.arange(T_OBS + T_PRED)[None, :]
    speed = rng.uniform(2, 15, (n, 1)) + rng.normal(0, 0.2, (n, 1)) * steps
    yaw = rng.normal(0, 0.05, (n, 1)) + rng.normal(0, 0.002, (n, 1)) * steps
    series = torch.tensor(np.stack([speed, yaw], -1))
    model = RidgeEgo(T_OBS, T_PRED)
    train = Batch(ego_past=series[:300, :T_OBS], ego_future=series[:300, T_OBS:])
    model.fit(train, Batch(ego_past=series[300:, :T_OBS], ego_future=series[300:, T_OBS:]))
    got = model(series[300:, :T_OBS]).values[:, 0].double()
    assert (got - series[300:, T_OBS:]).abs().max() < 1e-3


def _numpy_kalman(z: np.ndarray, q: float, r: float, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The textbook constant-velocity filter: state (position, velocity), x0 = (z0, 0),
    P0 = diag(r, 1), white-noise acceleration Q = q [[1/3, 1/2], [1/2, 1]], H = (1, 0)."""
    f = np.array([[1.0, 1.0], [0.0, 1.0]])
    noise = q * np.array([[1 / 3, 1 / 2], [1 / 2, 1.0]])
    h = np.array([[1.0, 0.0]])
    x, p = np.array([z[0], 0.0]), np.diag([r, 1.0])
    for value in z[1:]:
        x, p = f @ x, f @ p @ f.T + noise
        gain = (p @ h.T / (h @ p @ h.T + r)).ravel()
        x = x + gain * (value - x[0])
        p = (np.eye(2) - np.outer(gain, h)) @ p
    means, variances = [], []
    for _ in range(steps):
        x, p = f @ x, f @ p @ f.T + noise
        means.append(x[0])
        variances.append(p[0, 0] + r)
    return np.array(means), np.array(variances)


@pytest.mark.parametrize(("q", "r"), [(1e-4, 1e-3), (1e-2, 1e-6), (1.0, 1.0)])
def test_kalman_forecast_matches_numpy(q, r):
    rng = np.random.default_rng(5)
    z = np.cumsum(rng.normal(1.0, 0.5, (3, T_OBS)), 1)
    mean, var = _kalman_forecast(torch.tensor(z), q, r, T_PRED)
    for row in range(3):
        expected_mean, expected_var = _numpy_kalman(z[row], q, r, T_PRED)
        np.testing.assert_allclose(mean[row].numpy(), expected_mean, rtol=1e-10)
        np.testing.assert_allclose(var.numpy(), expected_var, rtol=1e-10)


def test_kalman_box_on_noise_free_linear_motion_is_constant_velocity():
    model = KalmanBox(T_PRED, IMAGE)
    model.fit(_linear_tracks(200, 6), _linear_tracks(20, 8))
    test = _linear_tracks(20, 7)
    got = model(test.box_past).values[:, 0].double()
    expected = constant_velocity(test.box_past.double(), T_PRED, scaling=True)
    assert (got - expected).abs().max() < 0.5  # px, the filter's start-up transient included
