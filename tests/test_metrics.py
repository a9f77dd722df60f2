"""Metrics against plain numpy references; Eq. 7 on known paths."""

from __future__ import annotations

import numpy as np
import torch

from nemo_lab.core.geometry import box_iou, cxcywh_to_xyxy, path_from_speed_yaw_rate, xyxy_to_cxcywh
from nemo_lab.metrics import BestOfK, GaussianCalibration, Pair, Scored


def _pairs(mean: torch.Tensor, cov: torch.Tensor, target: torch.Tensor) -> Scored:
    """A batch holding only a predictive pair (what the calibration metric reads)."""
    return Scored(target[:, None, None], target[:, None], pairs=(Pair(mean, cov, target),))


def _numpy_best_of_k(pred, target):
    ade, fde, best = [], [], []
    for b in range(pred.shape[0]):
        errs = [
            np.mean(np.sqrt(((pred[b, k] - target[b]) ** 2).sum(-1))) for k in range(pred.shape[1])
        ]
        k = int(np.argmin(errs))
        best.append(k)
        ade.append(errs[k])
        fde.append(np.sqrt(((pred[b, k, -1] - target[b, -1]) ** 2).sum()))
    return np.mean(ade), np.mean(fde), np.array(best)


def _numpy_iou(a, b):
    ax1, ay1, ax2, ay2 = a[0] - a[2] / 2, a[1] - a[3] / 2, a[0] + a[2] / 2, a[1] + a[3] / 2
    bx1, by1, bx2, by2 = b[0] - b[2] / 2, b[1] - b[3] / 2, b[0] + b[2] / 2, b[1] + b[3] / 2
    iw, ih = max(0, min(ax2, bx2) - max(ax1, bx1)), max(0, min(ay2, by2) - max(ay1, by1))
    inter = iw * ih
    return inter / (a[2] * a[3] + b[2] * b[3] - inter)


def test_best_of_k_and_fiou_match_numpy_in_several_updates():
    rng = np.random.default_rng(0)
    pred = rng.normal(0, 20, (37, 10, 20, 4)) + 300
    pred[..., 2:] = np.abs(pred[..., 2:] - 300) + 5
    target = rng.normal(0, 20, (37, 20, 4)) + 300
    target[..., 2:] = np.abs(target[..., 2:] - 300) + 5
    metric = BestOfK(with_iou=True)
    for part in (slice(0, 20), slice(20, 37)):
        metric.update(
            Scored(
                torch.tensor(pred[part, ..., :2]),
                torch.tensor(target[part, ..., :2]),
                boxes=torch.tensor(pred[part]),
                target_boxes=torch.tensor(target[part]),
            )
        )
    out = metric.compute()
    ade, fde, best = _numpy_best_of_k(pred[..., :2], target[..., :2])
    fiou = np.mean([_numpy_iou(pred[b, best[b], -1], target[b, -1]) for b in range(37)])
    np.testing.assert_allclose([out["ade"], out["fde"], out["fiou"]], [ade, fde, fiou], rtol=1e-9)


def test_scene_best_of_k_picks_one_mode_a_scene_and_matches_numpy():
    from nemo_lab.metrics.classes import SceneBestOfK

    rng = np.random.default_rng(1)
    pred = rng.normal(0, 5, (9, 4, 6, 2))
    target = rng.normal(0, 5, (9, 6, 2))
    scene = np.array([7, 7, 7, 2, 2, 9, 9, 9, 9])  # ids need not be ordered or dense
    metric = SceneBestOfK()
    metric.update(Scored(torch.tensor(pred), torch.tensor(target), scene=torch.tensor(scene)))
    out = metric.compute()
    err = np.sqrt(((pred - target[:, None]) ** 2).sum(-1))  # (B, K, T)
    ade, fde = [], []
    for s in np.unique(scene):
        rows = np.flatnonzero(scene == s)
        k = int(np.argmin(err[rows].mean(-1).sum(0)))
        ade += list(err[rows, k].mean(-1))
        fde += list(err[rows, k, -1])
    np.testing.assert_allclose([out["ade_scene"], out["fde_scene"]], [np.mean(ade), np.mean(fde)])
    per_agent, _, _ = _numpy_best_of_k(pred, target)
    assert per_agent < np.mean(ade)  # a mode per agent is never worse; here strictly better
    alone = SceneBestOfK()
    alone.update(Scored(torch.tensor(pred), torch.tensor(target), scene=torch.arange(9)))
    np.testing.assert_allclose(alone.compute()["ade_scene"], per_agent)  # one agent a scene


def test_calibration_matches_numpy():
    rng = np.random.default_rng(1)
    mean = rng.normal(size=(500, 2))
    a = rng.normal(size=(500, 2, 2))
    cov = a @ a.transpose(0, 2, 1) + 0.1 * np.eye(2)
    y = rng.normal(size=(500, 2)) * 1.5
    metric = GaussianCalibration()
    metric.update(_pairs(torch.tensor(mean), torch.tensor(cov), torch.tensor(y)))
    out = metric.compute()
    r = y - mean
    d2 = np.einsum("ni,nij,nj->n", r, np.linalg.inv(cov), r)
    nll = np.log(2 * np.pi) + 0.5 * np.log(np.linalg.det(cov)) + 0.5 * d2
    np.testing.assert_allclose(out["nll"], nll.mean(), rtol=1e-6)
    np.testing.assert_allclose(out["coverage_1sigma"], np.mean(d2 <= 1))
    np.testing.assert_allclose(out["coverage_2sigma"], np.mean(d2 <= 4))


def test_calibration_of_a_true_gaussian_is_ideal():
    torch.manual_seed(0)
    y = torch.randn(200_000, 2)
    metric = GaussianCalibration()
    metric.update(_pairs(torch.zeros_like(y), torch.eye(2).expand(200_000, 2, 2), y))
    out = metric.compute()
    assert abs(out["coverage_1sigma"] - 0.3935) < 0.005
    assert abs(out["coverage_2sigma"] - 0.8647) < 0.005


def test_eq7_path_straight_and_circle():
    dt = 0.1
    straight = path_from_speed_yaw_rate(np.full(20, 10.0), np.zeros(20), dt)
    np.testing.assert_allclose(straight[-1], [20.0, 0.0])
    # Quarter circle: 20 steps turning pi/2 in all; step i moves along the heading after i-1 turns.
    w = np.full(20, (np.pi / 2) / (20 * dt))
    path = path_from_speed_yaw_rate(np.full(20, 5.0), w, dt)
    heading = np.concatenate([[0.0], np.cumsum(w * dt)[:-1]])
    expected = np.cumsum(np.stack([0.5 * np.cos(heading), 0.5 * np.sin(heading)], -1), 0)
    np.testing.assert_allclose(path, expected)
    assert path[-1, 1] > 0  # positive yaw rate turns left (+y)
    torch_path = path_from_speed_yaw_rate(
        torch.full((20,), 5.0, dtype=torch.float64), torch.tensor(w), dt
    )
    np.testing.assert_allclose(torch_path.numpy(), path)


def test_box_conversions_and_iou():
    boxes = np.array([[10.0, 20.0, 50.0, 100.0]])
    np.testing.assert_allclose(cxcywh_to_xyxy(xyxy_to_cxcywh(boxes)), boxes)
    assert box_iou(boxes, boxes)[0] == 1.0
    assert box_iou(boxes, boxes + 100)[0] == 0.0
