"""Coherent modes: the samplers' statistics, the residual heads, non-oracle metrics and the
temperature fit, each against what its documentation says."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from nemo_lab.cli.main import main as cli
from nemo_lab.metrics import BestOfK, Scored
from nemo_lab.metrics.functional import COVERAGE_LEVELS, calibration, fit_temperature
from nemo_lab.models.baselines import ConstVelBox, ConstVelEgo
from nemo_lab.models.ego import EgoMotionNet
from nemo_lab.models.fol import FOLNet
from nemo_lab.models.forecast import Forecast
from nemo_lab.models.nemo import forecast_boxes
from nemo_lab.run.train import run
from tests.conftest import compose_config


def _ego(sampler: str, head: str = "absolute") -> EgoMotionNet:
    torch.manual_seed(0)
    net = EgoMotionNet(
        2, 20, 8, 16, gaussian=True, dropout=0.0, mc_dropout=False, head=head, sampler=sampler
    )
    with torch.no_grad():  # wide enough noise to see it
        net.decoder.head.bias[2:4] = -0.5
    return net.eval()


def _boxes(batch: int, steps: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    corner = torch.rand(batch, 1, 2, generator=g) * 500 + 100
    drift = torch.randn(batch, 1, 2, generator=g) * 3
    size = torch.rand(batch, 1, 2, generator=g) * 80 + 20
    t = torch.arange(steps, dtype=torch.float32)[None, :, None]
    x1y1 = corner + drift * t + 0.05 * t**2
    return torch.cat([x1y1, x1y1 + size + 0.5 * t], -1)


def test_per_mode_draws_have_the_predicted_mean_and_covariance_at_every_step():
    net = _ego("per_mode")
    past = torch.randn(1, 10, 2)
    torch.manual_seed(1)
    out = net(past, modes=40_000, sample=True)
    dist = out.dists[0]
    mu, cov = dist.mu[0], dist.covariance()[0]  # every mode feeds its mean back: one rollout
    torch.testing.assert_close(dist.mu, mu.expand_as(dist.mu))
    values = out.values  # (K, T, 2)
    centred = values - values.mean(0)
    empirical = torch.einsum("ktd,kte->tde", centred, centred) / (values.shape[0] - 1)
    torch.testing.assert_close(values.mean(0), mu, atol=0.02, rtol=0)
    torch.testing.assert_close(empirical, cov, atol=0.02, rtol=0.05)


def test_mean_first_makes_mode_zero_the_mean_path_in_evaluation_only():
    past = torch.randn(4, 10, 2)
    net = _ego("per_mode")
    net.decoder.mean_first = True
    torch.manual_seed(3)
    out = net(past, modes=5, sample=True)
    first = out.values.reshape(4, 5, 20, 2)[:, 0]
    torch.testing.assert_close(first, out.means.reshape(4, 5, 20, 2)[:, 0])
    assert (out.values.reshape(4, 5, 20, 2)[:, 1:] != first[:, None]).all()
    without = _ego("per_mode")
    torch.manual_seed(3)
    plain = without(past, modes=5, sample=True)  # the same draws for modes 1..K-1
    torch.testing.assert_close(
        out.values.reshape(4, 5, 20, 2)[:, 1:], plain.values.reshape(4, 5, 20, 2)[:, 1:]
    )
    one = net(past, modes=1, sample=True)  # K = 1: the one mode is the mean path, not a draw
    torch.testing.assert_close(one.values, one.means)
    torch.testing.assert_close(one.values, first)
    net.train()
    drawn = net(past, modes=5, sample=True).values.reshape(4, 5, 20, 2)
    assert (drawn[:, 0] != out.means.reshape(4, 5, 20, 2)[:, 0]).any()  # training: all draws
    drawn = net(past, modes=1, sample=True)
    assert (drawn.values != drawn.means).any()  # a training decode of one mode draws


def test_a_forecast_of_one_mode_is_the_mean_path_of_both_streams():
    """K = 1 of a Gaussian row (``eval k=1``, ``predict k=1``, its true- and constant-ego
    alternatives) had been one random draw of each stream, not the forecast it ranks first:
    the box ADE of a smoke RNN-AE's true-ego prior read 144.6 px at K = 1 against 17.9 at 4."""
    ego = _ego("per_mode")
    ego.decoder.mean_first = True
    torch.manual_seed(0)
    box = FOLNet((1920, 1200), 20, 8, 16, True, 0.0, False, ego_dim=2, mean_first=True).eval()
    past, boxes = torch.randn(3, 10, 2), _boxes(3, 10)
    args = (box, ego, boxes, None, past)
    one = forecast_boxes(*args, 1, sample=True, modes_differ=True)
    four = forecast_boxes(*args, 4, sample=True, modes_differ=True)
    mean = forecast_boxes(*args, 1, sample=False, modes_differ=False)
    torch.testing.assert_close(one.values, four.values[:, :1])
    torch.testing.assert_close(one.values, mean.values)
    assert (four.values[:, 1:] != four.values[:, :1]).any()  # the other modes are draws


@pytest.mark.parametrize(("modes", "masks"), [(1, None), (2, None), (3, None), (8, 2), (8, 3)])
def test_modes_without_covariances_are_a_distribution_only_when_they_span_a_plane(modes, masks):
    """An epistemic-only row at K = 1 (or 2), or K modes of one (two) dropout masks, had scored
    the NLL of a point (a line): a smoke RNN-E's ego NLL read 1753.9 at K = 1, 15.1 at 2, 1.5 at
    3 and -0.6 at 10; `eval masks=1` of it at K = 4 read 1294.2."""
    values = torch.randn(4, modes, 20, 2, generator=torch.Generator().manual_seed(modes))
    spread = Forecast(values, values, None, modes_differ=True, distinct_modes=masks)
    spans = min(modes, masks or modes) >= 3
    assert (spread.predictive(0) is not None) == spans == spread.has_distribution
    assert spread.first(1).distinct_modes == masks == spread.scaled(values[0, 0, 0]).distinct_modes
    covs = torch.eye(2).expand(4, modes, 20, 1, 2, 2)
    own = Forecast(values, values, covs, modes_differ=True, distinct_modes=masks)
    assert own.has_distribution and own.predictive(0) is not None  # the modes' own covariances


def test_an_epistemic_row_reports_no_distribution_from_fewer_than_three_modes(tmp_path):
    def spread(ego: dict, scored: bool) -> None:
        assert ego["ade_m_top1"] is not None
        assert all((ego[key] is not None) == scored for key in ("nll", "coverage_1sigma"))

    for k, scored in ((2, False), (3, True)):
        cfg = compose_config("experiment=ego/rnn_e", "debug=smoke", "logger=csv", f"k={k}")
        spread(run(cfg, tmp_path / str(k))["ego"], scored)
    for masks, scored in ((2, False), (3, True)):  # K = 3 modes of that many dropout masks
        out = tmp_path / f"masks{masks}"
        assert (
            cli(["eval", f"ckpt={tmp_path / '3'}", f"masks={masks}", f"hydra.run.dir={out}"]) == 0
        )
        spread(json.loads((out / "metrics.json").read_text())["ego"], scored)


def test_per_mode_trajectories_are_smoother_than_per_step_draws():
    past = torch.randn(8, 10, 2)
    rough = []
    for sampler in ("per_mode", "per_step"):
        torch.manual_seed(2)
        values = _ego(sampler)(past, modes=50, sample=True).values
        second = values[:, 2:] - 2 * values[:, 1:-1] + values[:, :-2]
        rough.append(second.pow(2).mean().item())
    assert rough[0] < 0.25 * rough[1], rough


def test_residual_heads_with_zero_weights_are_const_vel_exactly():
    boxes = _boxes(6, 10)
    for gaussian in (False, True):
        torch.manual_seed(3)
        net = FOLNet(
            (1920, 1200),
            20,
            8,
            16,
            gaussian=gaussian,
            dropout=0.0,
            mc_dropout=False,
            flow_dim=50,
            ego_dim=2,
            head="residual",
        )
        net.fit_normalisation(boxes, _boxes(6, 20, seed=1), torch.randn(6, 10, 50))
        with torch.no_grad():
            net.decoder.head.weight.zero_()
            net.decoder.head.bias.zero_()
        out = net(boxes, torch.randn(6, 10, 50), torch.randn(6, 20, 2))
        means = net.to_forecast(out, boxes, modes_differ=False).means
        assert torch.equal(means, ConstVelBox(20, scaling=True)(boxes).values)
    ego = EgoMotionNet(2, 20, 8, 16, gaussian=True, dropout=0.0, mc_dropout=False, head="residual")
    ego.norm.fit(torch.randn(50, 30, 2) * 3 + 5)
    with torch.no_grad():
        ego.decoder.head.weight.zero_()
        ego.decoder.head.bias.zero_()
    past = torch.randn(4, 10, 2) + 5
    means = ego.to_forecast(ego(past), modes_differ=False).means
    torch.testing.assert_close(means, ConstVelEgo(20)(past).values, rtol=0, atol=1e-5)


def test_residual_box_position_covariance_matches_its_draws():
    """Per-mode draws of increments, integrated: the position covariance the forecast reports
    is that of the sampled paths (one shared draw per mode: (sum L)(sum L)^T)."""
    boxes = _boxes(1, 10)
    torch.manual_seed(4)
    net = FOLNet(
        (1920, 1200),
        20,
        8,
        16,
        gaussian=True,
        dropout=0.0,
        mc_dropout=False,
        head="residual",
        sampler="per_mode",
    )
    net.fit_normalisation(boxes, _boxes(1, 20, seed=2), None)
    net.eval()
    torch.manual_seed(5)
    forecast = net.to_forecast(net(boxes, modes=30_000, sample=True), boxes, modes_differ=True)
    paths = forecast.values[0, :, :, :2].double()  # (K, T, 2)
    centred = paths - paths.mean(0)
    empirical = torch.einsum("ktd,kte->tde", centred, centred) / (paths.shape[0] - 1)
    reported = forecast.covs[0, 0, :, 0].double()
    torch.testing.assert_close(
        empirical, reported, rtol=0.05, atol=0.05 * reported.abs().max().item()
    )


def test_top1_and_independent_minima_match_numpy():
    rng = np.random.default_rng(0)
    pred = rng.normal(size=(5, 4, 6, 2))
    truth = rng.normal(size=(5, 6, 2))
    scores = rng.normal(size=(5, 4))
    boxes = np.concatenate([pred, np.abs(rng.normal(size=(5, 4, 6, 2))) + 0.5], -1)
    target_boxes = np.concatenate([truth, np.abs(rng.normal(size=(5, 6, 2))) + 0.5], -1)
    metric = BestOfK(with_iou=True)
    t = lambda a: torch.as_tensor(a)  # noqa: E731
    metric.update(
        Scored(t(pred), t(truth), scores=t(scores), boxes=t(boxes), target_boxes=t(target_boxes))
    )
    got = {k: v.item() for k, v in metric.compute().items()}
    dist = np.linalg.norm(pred - truth[:, None], axis=-1)
    top = scores.argmax(1)
    rows = np.arange(5)
    assert got["ade_top1"] == pytest.approx(dist[rows, top].mean(-1).mean())
    assert got["fde_top1"] == pytest.approx(dist[rows, top, -1].mean())
    assert got["min_fde"] == pytest.approx(dist[..., -1].min(1).mean())
    best = dist.mean(-1).argmin(1)
    assert got["fde"] == pytest.approx(dist[rows, best, -1].mean())

    def iou(a, b):
        ax1, ay1, ax2, ay2 = (
            a[..., 0] - a[..., 2] / 2,
            a[..., 1] - a[..., 3] / 2,
            a[..., 0] + a[..., 2] / 2,
            a[..., 1] + a[..., 3] / 2,
        )
        bx1, by1, bx2, by2 = (
            b[..., 0] - b[..., 2] / 2,
            b[..., 1] - b[..., 3] / 2,
            b[..., 0] + b[..., 2] / 2,
            b[..., 1] + b[..., 3] / 2,
        )
        iw = np.clip(np.minimum(ax2, bx2) - np.maximum(ax1, bx1), 0, None)
        ih = np.clip(np.minimum(ay2, by2) - np.maximum(ay1, by1), 0, None)
        inter = iw * ih
        return inter / ((ax2 - ax1) * (ay2 - ay1) + (bx2 - bx1) * (by2 - by1) - inter)

    final = np.maximum(boxes[:, :, -1], [[[-np.inf, -np.inf, 1.0, 1.0]]])
    ious = iou(final, target_boxes[:, None, -1])
    assert got["max_fiou"] == pytest.approx(ious.max(1).mean())
    assert got["fiou_top1"] == pytest.approx(ious[rows, top].mean())


def test_one_temperature_gives_a_normal_of_known_width_ideal_coverage_at_every_level():
    """Errors from a normal three times as wide as predicted: the NLL-optimal scale is 3, and
    under that one scale every level's ellipse holds its share of the truth."""
    torch.manual_seed(6)
    n = 40_000
    cov = torch.tensor([[4.0, 1.0], [1.0, 2.0]]).expand(n, 2, 2)
    truth = torch.distributions.MultivariateNormal(torch.zeros(2), cov[0]).sample((n,))
    overconfident = cov / 9.0  # sigma three times too small
    tau = fit_temperature(torch.zeros(n, 2), overconfident, truth, 1e-9)
    assert tau == pytest.approx(3.0, rel=0.03)
    _, inside = calibration(torch.zeros(n, 2), overconfident, truth, 1e-9, tau)
    for level, share in zip(COVERAGE_LEVELS, inside.double().mean(1), strict=True):
        assert abs(float(share) - level) < 0.01, level


def test_heavy_tailed_errors_cannot_be_right_at_every_level_under_one_scale():
    """Errors from a scale mixture (heavier tails than the predicted normal): the NLL scale is
    the NLL's minimum, and under it the coverage misses some levels by far (the report's
    coverage gap shows it)."""
    torch.manual_seed(7)
    n = 40_000
    scale = torch.where(torch.rand(n) < 0.8, 1.0, 4.0)[:, None]
    truth = torch.randn(n, 2) * scale
    cov = torch.eye(2).expand(n, 2, 2)
    tau = fit_temperature(torch.zeros(n, 2), cov, truth, 1e-9)
    nll, inside = calibration(torch.zeros(n, 2), cov, truth, 1e-9, tau)
    shares = inside.double().mean(1)
    gap = max(abs(float(s) - level) for s, level in zip(shares, COVERAGE_LEVELS, strict=True))
    assert gap > 0.05
    for other in (tau * 0.9, tau * 1.1):
        assert calibration(torch.zeros(n, 2), cov, truth, 1e-9, other)[0].mean() > nll.mean()
