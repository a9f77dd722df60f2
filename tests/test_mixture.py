"""Modes with probabilities (``models.mixture``): the ranking of components into modes, the
relaxed winner-takes-all loss and the weighted Eq. 4 against numpy, a mixture that learns two
futures of one past, the probabilities carried to the box stream and the metrics, and the box
stream's own mixture head (each mode its component and its ego future; a row end to end)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from nemo_lab.cli.main import main as cli
from nemo_lab.core.gaussian import Bivariate, mixture_moments
from nemo_lab.models.ego import EgoMotionNet
from nemo_lab.models.fol import FOLNet
from nemo_lab.models.forecast import StreamOutput
from nemo_lab.models.mixture import MixtureHead, ranked_modes
from nemo_lab.models.nemo import forecast_boxes
from nemo_lab.run.checkpoint import load_task
from nemo_lab.run.train import run
from tests.conftest import compose_config
from tests.test_models import _boxes


def _components(agents: int, components: int, steps: int = 3) -> StreamOutput:
    """Component c of agent b has the mean b * 10 + c at every step (so a row names itself)."""
    tag = torch.arange(agents)[:, None] * 10 + torch.arange(components)[None]
    means = tag.reshape(-1, 1, 1).float().expand(-1, steps, 2).clone()
    sigma = torch.full_like(means, 0.5)
    dist = Bivariate(means, sigma, torch.zeros(means.shape[:2]))
    return StreamOutput(means, means, (dist,), components)


def _draw(dists, noise):
    return dists[0].sample(noise[0])


def test_modes_are_the_components_by_probability_and_extra_modes_are_draws_of_them():
    logits = torch.log(torch.tensor([[0.2, 0.5, 0.3], [0.6, 0.1, 0.3]]))
    out = ranked_modes(_components(2, 3), logits, 5, _draw)
    means = out.means.reshape(2, 5, 3, 2)[..., 0, 0]
    np.testing.assert_array_equal(means.numpy(), [[1, 2, 0, 1, 2], [10, 12, 11, 10, 12]])
    np.testing.assert_allclose(
        out.probabilities.numpy(), [[0.5, 0.3, 0.2, 0, 0], [0.6, 0.3, 0.1, 0, 0]], atol=1e-6
    )
    values = out.values.reshape(2, 5, 3, 2)
    torch.testing.assert_close(values[:, :3], out.means.reshape(2, 5, 3, 2)[:, :3])
    assert (values[:, 3:] != out.means.reshape(2, 5, 3, 2)[:, 3:]).all()  # drawn
    # a draw shares its noise over the steps: its offset from the mean is the same each step
    offset = values[:, 3:] - out.means.reshape(2, 5, 3, 2)[:, 3:]
    torch.testing.assert_close(offset, offset[:, :, :1].expand_as(offset))


def test_fewer_modes_than_components_keep_the_most_probable_renormalised():
    logits = torch.log(torch.tensor([[0.2, 0.5, 0.3]]))
    out = ranked_modes(_components(1, 3), logits, 2, None)
    np.testing.assert_allclose(out.probabilities.numpy(), [[0.5 / 0.8, 0.3 / 0.8]], atol=1e-6)
    np.testing.assert_array_equal(out.means[:, 0, 0].numpy(), [1, 2])


def test_relaxed_winner_takes_all_loss_matches_numpy():
    head = MixtureHead(4, 3, relax=0.1)
    losses = torch.tensor([[2.0, 0.5, 1.0], [0.2, 3.0, 0.1]])
    logits = torch.tensor([[0.0, 1.0, -1.0], [2.0, 0.0, 0.5]])
    winner = np.array([1, 2])
    weights = np.full((2, 3), 0.05)
    weights[np.arange(2), winner] = 0.9
    log_p = logits.numpy() - np.log(np.exp(logits.numpy()).sum(1, keepdims=True))
    expected = ((weights * losses.numpy()).sum(1) - log_p[np.arange(2), winner]).mean()
    assert float(head.loss(losses, logits)) == pytest.approx(expected, rel=1e-6)


def test_weighted_eq4_matches_numpy_and_equal_weights_are_the_plain_mean():
    g = torch.Generator().manual_seed(0)
    means = torch.randn(2, 4, 3, 2, generator=g, dtype=torch.float64)
    a = torch.randn(2, 4, 3, 2, 2, generator=g, dtype=torch.float64)
    covs = a @ a.transpose(-1, -2)
    weights = torch.softmax(torch.randn(2, 4, generator=g, dtype=torch.float64), 1)
    mu, total = mixture_moments(means, covs, 1, weights)
    m, c, w = means.numpy(), covs.numpy(), weights.numpy()
    mu_ref = np.einsum("bk,bktd->btd", w, m)
    d = m - mu_ref[:, None]
    total_ref = np.einsum("bk,bktd,bkte->btde", w, d, d) + np.einsum("bk,bktde->btde", w, c)
    np.testing.assert_allclose(mu.numpy(), mu_ref, rtol=1e-12)
    np.testing.assert_allclose(total.numpy(), total_ref, rtol=1e-12)
    equal = torch.full((2, 4), 0.25, dtype=torch.float64)
    weighted, plain = mixture_moments(means, covs, 1, equal), mixture_moments(means, covs, 1)
    for x, y in zip(weighted, plain, strict=True):
        torch.testing.assert_close(x, y)


def _two_futures(n: int, g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """One past (steady 10 m/s), two equally likely futures: a left or a right turn."""
    past = torch.tensor([10.0, 0.0]).expand(n, 8, 2) + 0.01 * torch.randn(n, 8, 2, generator=g)
    side = torch.where(torch.rand(n, generator=g) < 0.5, 1.0, -1.0)
    future = torch.stack([torch.full((n, 6), 10.0), side[:, None].expand(n, 6) * 0.3], -1)
    return past, future


def test_a_mixture_learns_both_futures_of_one_past_and_their_probabilities():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    past, future = _two_futures(256, g)
    nets = {
        m: EgoMotionNet(2, 6, 16, 32, gaussian=True, dropout=0.0, mc_dropout=False, components=m)
        for m in (1, 2)
    }
    for net in nets.values():
        net.norm.fit(torch.cat([past, future], 1))
        # lr 3e-3: at 1e-2 the spreads' NLL spikes after ~500 steps and the two components
        # can fall together for a while, so the outcome hung on float rounding (threads)
        optimiser = torch.optim.Adam(net.parameters(), lr=3e-3)
        for _ in range(300):
            optimiser.zero_grad()
            net.loss(net(past), future).backward()
            optimiser.step()
        net.eval()
    with torch.no_grad():
        test_past, test_future = _two_futures(64, g)
        forecast = nets[2].to_forecast(nets[2](test_past, 2), modes_differ=True)
        single = nets[1].to_forecast(nets[1](test_past, 1), modes_differ=True)
    yaw = forecast.means[..., -1, 1]  # each mode's final yaw rate
    best = (forecast.means - test_future[:, None]).norm(dim=-1).mean(-1).min(1).values
    one = (single.means[:, 0] - test_future).norm(dim=-1).mean(-1)
    assert (yaw[:, 0] * yaw[:, 1] < 0).all() and yaw.abs().mean() > 0.15  # a turn each way
    left = (forecast.probabilities * (yaw > 0)).sum(1)  # each agent's probability of a left turn
    assert float(left.mean()) == pytest.approx(0.5, abs=0.1)  # on average, as often as a right
    assert best.mean() < 0.3 * one.mean()  # the single head forecasts between the turns


def test_the_box_stream_carries_the_ego_modes_probabilities_to_its_modes():
    torch.manual_seed(0)
    ego = EgoMotionNet(2, 20, 8, 16, gaussian=True, dropout=0.0, mc_dropout=False, components=3)
    box = FOLNet((1920, 1200), 20, 8, 16, True, 0.0, False, flow_dim=50, ego_dim=2)
    ego.eval(), box.eval()
    g = torch.Generator().manual_seed(2)
    scene = torch.tensor([4, 1, 4, 9])
    ego_past = torch.randn(10, 10, 2, generator=g)[scene]
    boxes, flow = _boxes(4, 10, g), torch.randn(4, 10, 50, generator=g)
    forecast = forecast_boxes(box, ego, boxes, flow, ego_past, 3, True, True, scene=scene)
    expected = ego(ego_past, 3).probabilities
    torch.testing.assert_close(forecast.probabilities, expected)
    torch.testing.assert_close(forecast.probabilities[0], forecast.probabilities[2])  # a scene
    assert forecast.mode_scores(1e-6).argmax(1).eq(0).all()  # top-1: the most probable


def test_a_mixture_trains_the_box_stream_on_one_ego_future_per_agent():
    torch.manual_seed(0)
    ego = EgoMotionNet(2, 5, 8, 16, gaussian=False, dropout=0.0, mc_dropout=False, components=4)
    out = ego(torch.randn(6, 7, 2))
    assert out.modes == 4 and out.logits.shape == (6, 4)
    most_probable = ego.one_future(out, draw=False)
    rows = torch.arange(6) * 4 + out.logits.argmax(1)
    torch.testing.assert_close(most_probable, out.values[rows])
    assert ego.one_future(out, draw=True).shape == (6, 5, 2)
    single = EgoMotionNet(2, 5, 8, 16, gaussian=False, dropout=0.0, mc_dropout=False)
    plain = single(torch.randn(6, 7, 2))
    assert single.one_future(plain, draw=True) is plain.values


def _box_mixture(components: int = 3, gaussian: bool = True, ego_dim: int = 2) -> FOLNet:
    torch.manual_seed(0)
    box = FOLNet(
        (1920, 1200), 6, 8, 16, gaussian, 0.0, False, ego_dim=ego_dim, components=components
    )
    g = torch.Generator().manual_seed(3)
    past, future = _boxes(32, 10, g), _boxes(32, 16, g)[:, 10:]
    box.fit_normalisation(past, future, None)
    return box.eval()


def test_a_box_mixture_trains_on_every_component_by_relaxed_winner_takes_all():
    box = _box_mixture(components=3)
    g = torch.Generator().manual_seed(4)
    past, future = _boxes(5, 10, g), _boxes(5, 16, g)[:, 10:]
    prior = torch.randn(5, 6, 2, generator=g)
    out = box(past, None, prior)
    assert out.modes == 3 and out.values.shape == (15, 6, 4) and out.logits.shape == (5, 3)
    target = box.targets(past, future).repeat_interleave(3, 0)
    centre, size = out.dists
    per_step = centre.loss(target[..., :2], "nll", 0.5) + size.loss(target[..., 2:], "nll", 0.5)
    expected = box.mixture.loss(per_step.reshape(5, 3, -1).mean(-1), out.logits)
    torch.testing.assert_close(box.loss(out, past, future), expected)
    box.loss(out, past, future).backward()
    assert box.mixture.offsets.grad.abs().sum() > 0 and box.mixture.logits.weight.grad is not None
    point = _box_mixture(components=2, gaussian=False)
    plain = point(past, None, prior)
    per_component = (plain.means - point.targets(past, future).repeat_interleave(2, 0)).pow(2)
    expected = point.mixture.loss(per_component.reshape(5, 2, -1).mean(-1), plain.logits)
    torch.testing.assert_close(point.loss(plain, past, future), expected)


def test_box_modes_are_its_components_by_probability_each_with_its_own_ego_future():
    box = _box_mixture(components=3)
    g = torch.Generator().manual_seed(5)
    past = _boxes(4, 10, g)
    one = torch.randn(4, 6, 2, generator=g)
    with torch.no_grad():
        components = box(past, None, one)  # as trained: every component, one prior
        forecast = box.to_forecast(box(past, None, one, modes=5, sample=True), past, True)
    probabilities = components.logits.softmax(1)
    order = probabilities.argsort(1, descending=True)
    decoded = box.to_forecast(components, past, True).means  # (4, 3, T, 4), component order
    ranked = decoded[torch.arange(4)[:, None], order]
    torch.testing.assert_close(forecast.means[:, :3], ranked)
    torch.testing.assert_close(forecast.means[:, 3:], ranked[:, :2])
    torch.testing.assert_close(forecast.values[:, :3], forecast.means[:, :3])  # the means
    assert (forecast.values[:, 3:, :, :2] != forecast.means[:, 3:, :, :2]).all()  # draws
    expected = torch.cat([probabilities.gather(1, order), torch.zeros(4, 2)], 1)
    torch.testing.assert_close(forecast.probabilities, expected)
    assert forecast.mode_scores(1e-6).argmax(1).eq(0).all()  # top-1: the most probable
    per_mode = one.repeat_interleave(5, 0).clone()
    per_mode[2::5] += 1.0  # another ego future for mode 2 of every agent only
    with torch.no_grad():
        moved = box.to_forecast(box(past, None, per_mode, modes=5), past, True).means
    changed = (moved != forecast.means).flatten(2).any(-1)
    assert changed[:, 2].all() and not changed[:, [0, 1, 3, 4]].any()


def test_forecast_boxes_carries_the_box_mixtures_probabilities():
    torch.manual_seed(0)
    ego = EgoMotionNet(2, 6, 8, 16, gaussian=True, dropout=0.0, mc_dropout=False).eval()
    box = _box_mixture(components=2)
    g = torch.Generator().manual_seed(6)
    past, ego_past = _boxes(3, 10, g), torch.randn(3, 10, 2, generator=g)
    forecast = forecast_boxes(box, ego, past, None, ego_past, 4, True, True)
    assert forecast.probabilities.shape == (3, 4)
    torch.testing.assert_close(forecast.probabilities.sum(1), torch.ones(3))
    assert (forecast.probabilities[:, 2:] == 0).all()


def test_a_box_mixture_row_runs_end_to_end_and_its_checkpoint_evaluates(tmp_path):
    overrides = ("debug=smoke", "logger=csv", "box.net.components=3", "box.net.wta_relax=0.2")
    out = tmp_path / "run"
    run(compose_config("experiment=rnn_a", *overrides), out, experiment="rnn_a")
    box = json.loads((out / "metrics.json").read_text())["box"]
    assert all(
        math.isfinite(box[k]) for k in ("ade_px_top1", "ade_px_eqk", "nll", "brier_min_fde_px")
    )
    task, _ = load_task(out / "checkpoints" / "final.ckpt")
    assert task.box.multimodal and task.modes_differ
    args = [f"ckpt={out}", "split=val", f"hydra.run.dir={tmp_path / 'eval'}"]
    assert cli(["eval", *args]) == 0
    # its box modes differ without draws, its ego stream's (RNN-A's) would not: refused
    assert cli(["eval", f"ckpt={out}", "draws=false", f"hydra.run.dir={tmp_path / 'd'}"]) == 1
    with pytest.raises(ValueError, match="neither"):  # modes that would all be one forecast
        run(
            compose_config("experiment=rnn_a", "debug=smoke", "sampler.draws=false"),
            tmp_path / "means",
            experiment="rnn_a",
        )
    with pytest.raises(ValueError, match="one stream a mixture head"):
        run(
            compose_config("experiment=rnn_a", *overrides, "ego.net.components=3"),
            tmp_path / "both",
            experiment="rnn_a",
        )
