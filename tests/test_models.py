"""Model contracts: where dropout is on, batched modes equal a per-agent loop, a tiny model
overfits a tiny batch, and the Const-Vel baselines do what the paper says."""

from __future__ import annotations

import pytest
import torch

from nemo_lab.core.gaussian import Bivariate
from nemo_lab.core.geometry import xyxy_to_cxcywh
from nemo_lab.data.batch import Batch
from nemo_lab.models.baselines import ConstVelBox, ConstVelEgo
from nemo_lab.models.decoder import Decoder
from nemo_lab.models.ego import EgoMotionNet
from nemo_lab.models.fitted import RidgeEgo
from nemo_lab.models.fol import FOLNet
from nemo_lab.models.layers import Standardizer, embedding


def _boxes(batch: int, steps: int, generator: torch.Generator) -> torch.Tensor:
    corner = torch.rand(batch, 1, 2, generator=generator) * 500 + 100
    drift = torch.randn(batch, 1, 2, generator=generator) * 3
    size = torch.rand(batch, 1, 2, generator=generator) * 80 + 20
    t = torch.arange(steps, dtype=torch.float32)[None, :, None]
    x1y1 = corner + drift * t
    return torch.cat([x1y1, x1y1 + size + 0.5 * t], -1)


def _nets(epistemic: bool, aleatoric: bool, **spreads):
    """Both streams, the same weights for the same seed; ``spreads``: ``mean_loss`` and
    ``spread_gradient`` for both."""
    torch.manual_seed(0)
    ego = EgoMotionNet(
        2,
        20,
        8,
        16,
        gaussian=aleatoric,
        dropout=0.3 if epistemic else 0.0,
        mc_dropout=epistemic,
        **spreads,
    )
    box = FOLNet(
        (1920, 1200),
        20,
        8,
        16,
        gaussian=aleatoric,
        dropout=0.3 if epistemic else 0.0,
        mc_dropout=epistemic,
        flow_dim=50,
        ego_dim=2,
        **spreads,
    )
    return ego, box


def test_dropout_is_on_at_eval_only_for_epistemic_rows():
    past = torch.randn(4, 10, 2)
    for epistemic in (False, True):
        ego, _ = _nets(epistemic, aleatoric=False)
        ego.eval()
        out = ego(past, modes=5).values.reshape(4, 5, 20, 2)
        spread = (out - out[:, :1]).abs().max().item()
        assert (spread > 1e-4) == epistemic
        torch.manual_seed(1)
        a = ego(past).values
        torch.manual_seed(2)
        b = ego(past).values
        assert torch.equal(a, b) != epistemic
    ego, _ = _nets(epistemic=False, aleatoric=False)
    ego.train()
    assert not ego.decoder.dropout.active  # p = 0: deterministic rows have no dropout at all


def test_modes_share_the_masks_they_are_given_and_keep_their_own_draws():
    """``masks`` N: an agent's modes k and k + N have one dropout mask (the same mean path,
    different draws); as many masks as modes or more is one per mode, and training is a mask a
    row."""
    past = torch.randn(3, 10, 2)
    ego, _ = _nets(epistemic=True, aleatoric=True)
    ego.eval()
    ego.decoder.dropout.masks = 2
    torch.manual_seed(4)
    out = ego(past, modes=5, sample=True)
    means, values = out.means.reshape(3, 5, 20, 2), out.values.reshape(3, 5, 20, 2)
    torch.testing.assert_close(means[:, [0, 1, 0]], means[:, [2, 3, 4]])
    assert not torch.allclose(means[:, 0], means[:, 1])  # two masks, two mean paths
    assert not torch.allclose(values[:, 0], values[:, 2])  # one mask, two draws
    for masks in (None, 5, 9):  # one per mode (as many or more masks than modes)
        ego.decoder.dropout.masks = masks
        torch.manual_seed(4)
        each = ego(past, modes=5, sample=True).means.reshape(3, 5, 20, 2)
        assert not torch.allclose(each[:, 0], each[:, 2])
    ego.train()
    ego.decoder.dropout.masks = 1
    torch.manual_seed(4)
    trained = ego(past, modes=5).means.reshape(3, 5, 20, 2)
    assert not torch.allclose(trained[:, 0], trained[:, 1])  # training: a mask a row


def test_batched_modes_equal_a_loop_over_agents_and_modes():
    """Folding K modes and all agents into one batch changes nothing about any single one."""
    ego, box = _nets(epistemic=True, aleatoric=True)
    ego.eval()
    box.eval()
    g = torch.Generator().manual_seed(0)
    boxes = _boxes(3, 10, g)
    flow = torch.randn(3, 10, 50, generator=g)
    past = torch.randn(3, 10, 2, generator=g)
    torch.manual_seed(7)
    ego_out = ego(past, modes=4, sample=True)
    box_out = box(boxes, flow, ego_out.values, modes=4, sample=True)
    modes = box.to_forecast(box_out, boxes, modes_differ=True).values
    assert modes.shape == (3, 4, 20, 4)
    assert (modes[:, 1:] - modes[:, :1]).abs().amax() > 0  # the modes differ
    # Without sampling and dropout, batched and looped outputs are identical.
    ego_d, box_d = _nets(epistemic=False, aleatoric=False)
    ego_d.eval()
    box_d.eval()
    prior = ego_d(past, modes=2).values
    joint = box_d(boxes, flow, prior, modes=2).values
    for agent in range(3):
        for mode in range(2):
            row = agent * 2 + mode
            alone = box_d(
                boxes[agent : agent + 1],
                flow[agent : agent + 1],
                ego_d(past[agent : agent + 1]).values,
                modes=1,
            ).values
            torch.testing.assert_close(joint[row : row + 1], alone, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize(("head", "ratio"), [("offset", 0.02), ("residual", 0.05)])
def test_tiny_model_overfits_a_tiny_batch(head, ratio):
    """The residual head starts at Const-Vel, so its first loss is already small."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    boxes = _boxes(8, 30, g)
    flow = torch.randn(8, 10, 50, generator=g)
    ego = EgoMotionNet(2, 20, 16, 32, gaussian=True, dropout=0.0, mc_dropout=False)
    box = FOLNet(
        (1920, 1200),
        20,
        16,
        32,
        gaussian=False,
        dropout=0.0,
        mc_dropout=False,
        flow_dim=50,
        ego_dim=2,
        head=head,
    )
    box.fit_normalisation(boxes[:, :10], boxes[:, 10:], flow)
    past, future = torch.randn(8, 10, 2), torch.randn(8, 20, 2)
    opt = torch.optim.Adam(list(ego.parameters()) + list(box.parameters()), lr=1e-2)
    first = None
    for _ in range(300):
        eo = ego(past)
        bo = box(boxes[:, :10], flow, eo.values)
        box_loss = box.loss(bo, boxes[:, :10], boxes[:, 10:])
        loss = box_loss + 0.2 * ego.loss(eo, future)
        first = first if first is not None else box_loss.item()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert box_loss.item() < ratio * first, (first, box_loss.item())


def test_const_vel_baselines():
    past = torch.tensor([[[1.0, 0.1], [2.0, 0.2]]])
    out = ConstVelEgo(3)(past)
    assert out.values.shape == (1, 1, 3, 2)
    torch.testing.assert_close(out.values[0, 0], torch.tensor([[2.0, 0.2]] * 3))
    boxes = torch.tensor([[[0.0, 0.0, 10.0, 10.0], [2.0, 1.0, 14.0, 13.0]]])
    fixed = ConstVelBox(2, scaling=False)(boxes).values[0, 0]
    scaled = ConstVelBox(2, scaling=True)(boxes).values[0, 0]
    torch.testing.assert_close(
        fixed, torch.tensor([[11.0, 9.0, 12.0, 12.0], [14.0, 11.0, 12.0, 12.0]])
    )
    torch.testing.assert_close(
        scaled, torch.tensor([[11.0, 9.0, 14.0, 14.0], [14.0, 11.0, 16.0, 16.0]])
    )


@pytest.mark.parametrize("gaussian", [False, True])
def test_relative_inputs_forecast_a_still_track_as_still(gaussian):
    """``inputs="relative"``: a track that has not moved, seen from an ego at rest, is
    forecast exactly where it is, even after training has moved every weight away from its
    initial value (here: random weights and biases); ``"absolute"`` inputs are not."""
    g = torch.Generator().manual_seed(3)
    boxes = _boxes(16, 30, g)
    ego = EgoMotionNet(2, 20, 8, 16, gaussian=True, dropout=0.0, mc_dropout=False)
    ego.norm.fit(torch.rand(16, 30, 2, generator=g) * torch.tensor([15.0, 0.2]) + 1.0)
    still_box = boxes[:2, :1].expand(2, 10, 4)
    at_rest = ego.norm(torch.zeros(2, 20, 2))  # the ego stream's normalised units
    means = {}
    for inputs in ("absolute", "relative"):
        torch.manual_seed(0)
        net = FOLNet((1920, 1200), 20, 8, 16, gaussian, 0.0, False, ego_dim=2, inputs=inputs)
        noisy_future = boxes[:, 10:] + torch.randn(16, 20, 4, generator=g) * 5
        net.fit_normalisation(boxes[:, :10], noisy_future, None, ego.norm)
        with torch.no_grad():
            for p in net.parameters():
                p.copy_(torch.randn(p.shape, generator=g) * 0.5)
        out = net(still_box, None, at_rest)
        means[inputs] = net.to_forecast(out, still_box, modes_differ=False).means[:, 0]
    last = xyxy_to_cxcywh(still_box[:, -1:]).expand(2, 20, 4)
    torch.testing.assert_close(means["relative"], last, rtol=0, atol=1e-4)
    assert (means["absolute"] - last).abs().max() > 1.0


def test_relative_inputs_with_a_prior_need_the_ego_normaliser():
    net = FOLNet((1920, 1200), 20, 8, 16, False, 0.0, False, ego_dim=2, inputs="relative")
    boxes = _boxes(4, 30, torch.Generator().manual_seed(0))
    with pytest.raises(ValueError, match="ego normaliser"):
        net.fit_normalisation(boxes[:, :10], boxes[:, 10:], None)
    with pytest.raises(ValueError, match="box inputs"):
        FOLNet((1920, 1200), 20, 8, 16, False, 0.0, False, inputs="centred")


def _reference_decode(dec, h, prev, steps, prior, base, per_mode):
    """The decoder written plainly, step by step: the prior embedded and each pair's
    distribution built and drawn every step (what ``Decoder`` computes in fewer operations)."""
    mask = dec.dropout.mask(h)
    noise = [torch.randn(h.shape[0], 2) for _ in range(dec.pairs)] if per_mode else None
    means, values, mus, sigmas = [], [], [], []
    for t in range(steps):
        inp = torch.cat([dec.feedback_embed(prev), dec.prior_embed(prior[:, t])], -1)
        h = dec.cell(inp, h)
        raw = dec.head(dec.dropout(h, mask))
        dists = [Bivariate.from_raw(raw[..., 5 * i : 5 * i + 5]) for i in range(dec.pairs)]
        dists = [
            Bivariate(d.mu + base[:, 2 * i : 2 * i + 2], d.sigma, d.rho)
            for i, d in enumerate(dists)
        ]
        mean = torch.cat([d.mu for d in dists], -1)
        drawn = [
            d.sample(noise[i] if per_mode else None) if i < dec.sampled_pairs else d.mu
            for i, d in enumerate(dists)
        ]
        value = torch.cat(drawn, -1)
        prev = mean if per_mode else value
        means.append(mean)
        values.append(value)
        mus.append(torch.cat([d.mu for d in dists], -1))
        sigmas.append(torch.cat([torch.cat([d.sigma, d.rho[..., None]], -1) for d in dists], -1))
    return [torch.stack(x, 1) for x in (means, values, mus, sigmas)]


@pytest.mark.parametrize("sampler", ["per_mode", "per_step"])
@pytest.mark.parametrize("bias", [True, False])
def test_decoder_equals_a_plain_step_by_step_decode(sampler, bias):
    """The decoder's shortcuts (the distributions and per-mode draws after the loop, the prior
    embedded at once) change no number beyond float rounding."""
    torch.manual_seed(3)
    dec = Decoder(
        embedding(4, 8, bias),
        16,
        12,
        4,
        2,
        dropout=0.3,
        mc_dropout=True,
        prior_embed=embedding(2, 8, bias),
        sampler=sampler,
        sampled_pairs=1,
        bias=bias,
    ).eval()
    with torch.no_grad():  # a bias on every output, so the partly biased head has one to mask
        dec.head.bias.normal_()
    h, prev, prior, base = (
        torch.randn(6, 12),
        torch.randn(6, 4),
        torch.randn(6, 5, 2),
        torch.randn(6, 4),
    )
    torch.manual_seed(7)
    out = dec(h, prev, 5, modes=1, sample=True, prior=prior, base=base)
    torch.manual_seed(7)
    means, values, mus, spreads = _reference_decode(
        dec, h, prev, 5, prior, base, sampler == "per_mode"
    )
    got_spreads = torch.cat([torch.cat([d.sigma, d.rho[..., None]], -1) for d in out.dists], -1)
    torch.testing.assert_close(out.means, means, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out.values, values, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(torch.cat([d.mu for d in out.dists], -1), mus, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(got_spreads, spreads, rtol=1e-5, atol=1e-6)
    assert not torch.allclose(out.values, out.means)  # the draws are there to compare


def _trunk_gradients(stream, share, loss_of, mean_loss):
    """Every parameter's gradient of ``stream``'s net built with ``spread_gradient=share``
    except the head's (whose spread rows the NLL trains at every share)."""
    ego, box = _nets(False, True, mean_loss=mean_loss, spread_gradient=share)
    net = ego if stream == "ego" else box
    loss_of(net).backward()
    return {
        name: p.grad.clone()
        for name, p in net.named_parameters()
        if p.grad is not None and not name.startswith("decoder.head")
    }


@pytest.mark.parametrize("mean_loss", ["mse", "nll"])
@pytest.mark.parametrize("stream", ["ego", "box"])
def test_spread_gradient_scales_what_the_spreads_nll_gives_the_network(stream, mean_loss):
    """``spread_gradient=0``: below the head, the gradient is the means' loss alone (squared
    error, or the beta-NLL with the spreads held: as for a point head); at 0.25 a quarter of
    the spreads' gradient is added; at 1 all of it; the forecast is the same function of the
    weights at every share."""
    gen = torch.Generator().manual_seed(1)
    if stream == "ego":
        past, future = torch.randn(6, 10, 2, generator=gen), torch.randn(6, 20, 2)

        def decode(n):
            return n(past)

        def target(n):
            return n.norm(future)

        def loss_of(n):
            return n.loss(decode(n), future)
    else:
        boxes = _boxes(6, 30, gen)
        flow, prior = torch.randn(6, 10, 50, generator=gen), torch.randn(6, 20, 2, generator=gen)

        def decode(n):
            return n(boxes[:, :10], flow, prior)

        def target(n):
            return n.targets(boxes[:, :10], boxes[:, 10:])

        def loss_of(n):
            return n.loss(decode(n), boxes[:, :10], boxes[:, 10:])

    def means_loss(n):
        """The loss as a function of the means alone (the spreads held)."""
        total = 0.0
        for i, d in enumerate(decode(n).dists):
            y = target(n)[..., 2 * i : 2 * i + 2]
            if mean_loss == "mse":
                total = total + (y - d.mu).pow(2).sum(-1)
            else:
                held = Bivariate(d.mu, d.sigma.detach(), d.rho.detach())
                total = total + held.weighted_nll(y, n.nll_beta)
        return total.mean()

    point = _trunk_gradients(stream, 0.0, loss_of, mean_loss)
    mean_only = _trunk_gradients(stream, 0.0, means_loss, mean_loss)
    quarter = _trunk_gradients(stream, 0.25, loss_of, mean_loss)
    shared = _trunk_gradients(stream, 1.0, loss_of, mean_loss)
    assert point.keys() == mean_only.keys() == shared.keys() and point
    for name, grad in point.items():
        torch.testing.assert_close(grad, mean_only[name], rtol=1e-4, atol=1e-7)
        torch.testing.assert_close(
            quarter[name], grad + 0.25 * (shared[name] - grad), rtol=1e-3, atol=1e-6
        )
    assert any(not torch.allclose(shared[n], point[n], rtol=1e-3, atol=1e-6) for n in point)
    with pytest.raises(ValueError, match="spread_gradient"):
        Decoder(embedding(4, 8), 8, 12, 4, 2, 0.0, False, spread_gradient=1.5)
    ego, box = _nets(False, True, mean_loss=mean_loss, spread_gradient=0.25)
    net = ego if stream == "ego" else box
    with torch.no_grad():
        net.eval()
        torch.testing.assert_close(decode(net).means, decode(net.train()).means)


def test_a_spread_mlp_sets_the_spreads_and_leaves_the_means_to_the_head():
    """``spread_hidden``: the spreads are the MLP's (perturbing it moves them, not the means),
    and with ``spread_gradient=0`` the spreads' NLL gives the cell no gradient."""
    torch.manual_seed(0)
    dec = Decoder(embedding(2, 8), 8, 12, 2, 1, 0.0, False, spread_gradient=0.0, spread_hidden=6)
    h, prev, truth = torch.randn(5, 12), torch.randn(5, 2), torch.randn(5, 4, 2)
    before = dec(h, prev, 4, modes=1)
    with torch.no_grad():
        dec.spread_head[-1].bias.add_(0.5)
        after = dec(h, prev, 4, modes=1)
    torch.testing.assert_close(after.means, before.means)
    assert not torch.allclose(after.dists[0].sigma, before.dists[0].sigma)
    spread_only = Bivariate(before.dists[0].mu.detach(), before.dists[0].sigma, before.dists[0].rho)
    spread_only.nll(truth).mean().backward()
    assert all(p.grad is None or not p.grad.any() for p in dec.cell.parameters())
    assert dec.spread_head[0].weight.grad.abs().sum() > 0


def small_joint_task(box_options=(), ego_options=(), **options):
    """A joint task of small Gaussian streams (an ego prior, 50 flow features), seed 0; the
    nets' arguments updated by ``box_options`` / ``ego_options``."""
    from nemo_lab.lit.box_task import BoxTask

    small_net = {"t_pred": 20, "embed_dim": 8, "hidden_dim": 16, "gaussian": True}
    small_net |= {"dropout": 0.0, "mc_dropout": False}
    box_net = {"_target_": "nemo_lab.models.fol.FOLNet", "image_size": [1920, 1200], **small_net}
    box_net |= {"flow_dim": 50, "ego_dim": 2, **dict(box_options)}
    ego_net = {"_target_": "nemo_lab.models.ego.EgoMotionNet", "dim": 2, **small_net}
    ego_net |= dict(ego_options)
    torch.manual_seed(0)
    return BoxTask(box_net, ego_net, k=3, **options)


def two_scene_batch():
    """A batch for ``small_joint_task`` of two scenes (rows 0-1 and 2-3), each one ego past and
    future, 50 flow features."""

    g = torch.Generator().manual_seed(3)
    ego_past, ego_future = torch.randn(2, 10, 2, generator=g), torch.randn(2, 20, 2, generator=g)
    boxes = _boxes(4, 30, g)
    return Batch(
        ego_past=ego_past[[0, 0, 1, 1]],
        ego_future=ego_future[[0, 0, 1, 1]],
        box_past=boxes[:, :10],
        box_future=boxes[:, 10:],
        flow_past=torch.randn(4, 10, 50, generator=g),
        scene=torch.tensor([0, 0, 1, 1]),
    )


@pytest.mark.parametrize("own_prior", ["draw", "mean"])
def test_the_box_stream_trains_on_a_draw_of_the_ego_forecast_or_its_mean(own_prior):
    """``own_prior=mean`` conditions training on the ego mean path (what top-1 is conditioned on
    at test), one per scene; ``draw`` on one draw of the Gaussian ego forecast."""
    task, batch = small_joint_task(own_prior=own_prior), two_scene_batch()
    prior, _ = task._training_prior(batch, None, validating=False)
    mean = task.ego(batch.ego_past[[0, 2]]).values.repeat_interleave(2, 0)
    assert torch.equal(prior[0], prior[1])  # one ego future per scene
    if own_prior == "mean":
        torch.testing.assert_close(prior, mean)
    else:
        assert (prior - mean).abs().amax() > 1e-3


def test_an_unknown_own_prior_is_refused():
    from nemo_lab.lit.box_task import BoxTask

    const_vel = {"_target_": "nemo_lab.models.baselines.ConstVelBox", "t_pred": 5}
    with pytest.raises(ValueError, match="own_prior must be one of"):
        BoxTask(const_vel, k=1, own_prior="mode")
    held = {"_target_": "nemo_lab.models.baselines.ConstVelEgo", "t_pred": 5}
    with pytest.raises(ValueError, match="ConstVelEgo: a fixed forecaster gives the box stream no"):
        BoxTask({**const_vel, "scaling": False}, held, k=1)  # train refuses ego=const_vel


def _fitted_ridge_task(**options):
    """A small RNN-AE box stream on a ridge ego stream fitted to smooth odometry, and a batch of
    two scenes (rows 0-1 and 2-3)."""
    from nemo_lab.lit.box_task import BoxTask

    small_net = {"t_pred": 20, "embed_dim": 8, "hidden_dim": 16, "gaussian": True}
    box_net = {"_target_": "nemo_lab.models.fol.FOLNet", "image_size": [1920, 1200], **small_net}
    box_net |= {"dropout": 0.2, "mc_dropout": True, "flow_dim": 50, "ego_dim": 2}
    ridge = {"_target_": "nemo_lab.models.fitted.RidgeEgo", "t_obs": 10, "t_pred": 20}
    torch.manual_seed(0)
    task = BoxTask(box_net, ridge, k=4, **options)
    g = torch.Generator().manual_seed(4)
    speed = 8 + torch.randn(60, 1, 1, generator=g) + 0.1 * torch.arange(30.0)[None, :, None]
    odometry = torch.cat([speed, 0.05 * torch.randn(60, 30, 1, generator=g)], -1)
    task.ego.fit(*(Batch(ego_past=odometry[:, :10], ego_future=odometry[:, 10:]),) * 2)
    boxes = _boxes(4, 30, g)
    rows = torch.tensor([0, 0, 1, 1])
    batch = Batch(
        ego_past=odometry[rows, :10],
        ego_future=odometry[rows, 10:],
        box_past=boxes[:, :10],
        box_future=boxes[:, 10:],
        flow_past=torch.randn(4, 10, 50, generator=g),
        scene=rows,
    )
    return task, batch


def test_a_fitted_ego_forecast_is_the_prior_of_every_mode_and_does_not_train():
    """``ego=ridge`` with an ego prior: the ridge forecast's mean path (in units of its spread)
    conditions every box mode at test and in training (the true future by ``prior_schedule``);
    the ego stream has no optimiser group and no loss."""
    from nemo_lab.models.nemo import forecast_boxes

    optimizer = {"_target_": "torch.optim.RMSprop", "_partial_": True, "lr": 1e-3}
    task, batch = _fitted_ridge_task(box_optimizer=optimizer, ego_optimizer=optimizer)
    assert task.ego_fitted and [name for name, *_ in task.optimiser_groups()] == ["box"]
    prior = task.ego.norm(task.ego(batch.ego_past).values[:, 0])
    assert (prior - task.ego.norm(batch.ego_future)).abs().amax() > 1e-3
    task.eval()
    torch.manual_seed(1)
    forecast = task.forecast(batch)
    torch.manual_seed(1)
    given = forecast_boxes(
        task.box, None, batch.box_past, batch.flow_past, None, 4, True, True, prior=prior
    )
    assert forecast.values.shape[1] == 4 and forecast.modes_differ  # the box stream's masks
    torch.testing.assert_close(forecast.values, given.values, rtol=0, atol=0)
    for schedule, expected in (([1.0, 0.0], prior), ([0.0, 1.0], task.ego.norm(batch.ego_future))):
        task.prior_schedule = schedule  # validation reads its end
        torch.testing.assert_close(task._fitted_training_prior(batch, validating=True), expected)
    _, parts = task.decode_loss(batch, validating=True)
    assert parts["loss_ego"] is None and torch.isfinite(parts["loss_box"])


def test_ridge_ego_draws_are_its_mean_path_and_its_residual_gaussian():
    """Draw 0 is the mean path; the others scatter around it with the training residuals'
    second moment, one standard-normal pair per draw for all steps (coherent paths)."""
    task, batch = _fitted_ridge_task()
    ridge = task.ego
    torch.manual_seed(3)
    draws = ridge.residual_draws(batch.ego_past[:1].expand(4000, -1, -1), 8)
    mean = ridge(batch.ego_past[:1]).values[:, 0]
    torch.testing.assert_close(draws[:, 0], mean.expand(4000, -1, -1))
    offsets = (draws[:, 1:] - mean[:, None]).double().flatten(0, 1)
    second = torch.einsum("nti,ntj->tij", offsets, offsets) / offsets.shape[0]
    torch.testing.assert_close(second, ridge.residual_cov[:, 0], rtol=0.1, atol=1e-6)
    speed = torch.stack([offsets[:, 10, 0], offsets[:, -1, 0]])  # one pair for all steps
    assert torch.corrcoef(speed)[0, 1] > 0.999


def test_a_feature_constant_in_training_is_read_unscaled_and_forecast_as_constant(caplog):
    """A yaw rate that is 0 in every training window (a straight road) made the ridge row's
    forecasts NaN and the networks' normaliser turn a test yaw rate of 0.01 into 1e4; its
    forecast stays the training constant (an untrained offset is not let through at scale 1)."""
    g = torch.Generator().manual_seed(0)

    def windows(n: int, yaw: float) -> Batch:
        past, future = torch.randn(n, 10, 2, generator=g), torch.randn(n, 20, 2, generator=g)
        past[..., 1], future[..., 1] = yaw, yaw
        return Batch(ego_past=past, ego_future=future)

    train, test = windows(200, 0.0), windows(5, 0.01)
    ridge = RidgeEgo(10, 20)
    with caplog.at_level("WARNING", logger="nemo_lab.models.layers"):
        ridge.fit(train, windows(50, 0.0))
        norm = Standardizer(2, "ego odometry").fit(torch.cat([train.ego_past, train.ego_future], 1))
    assert ridge.spread[1] == 1.0 and norm.input_scale[1] == 1.0 and norm.std[0] > 0.9
    assert torch.isfinite(ridge(test.ego_past).values).all()
    assert norm(test.ego_past)[..., 1].abs().max() < 0.02
    assert norm.inverse(torch.full((3, 2), 0.5))[:, 1].abs().max() < 1e-5
    torch.testing.assert_close(norm.inverse(norm(test.ego_past))[..., 0], test.ego_past[..., 0])
    assert "ego odometry: feature(s) [1] constant over the training split" in caplog.text


def test_a_fitted_ego_forecast_drawn_conditions_box_mode_k_on_draw_k_per_scene():
    """``fitted_prior=draws``: mode k of every agent of a scene is conditioned on the same
    draw k of the ridge forecast (draw 0 its mean path); training reads one draw per scene,
    validation the mean path; the mean path for every mode is the default."""
    from nemo_lab.models.nemo import Scenes, fitted_prior, forecast_boxes

    task, batch = _fitted_ridge_task(fitted_prior="draws")
    assert task.fitted_draws and task.modes_differ
    task.eval()
    torch.manual_seed(1)
    forecast = task.forecast(batch)
    torch.manual_seed(1)
    scenes = Scenes.of(batch.scene, 4, batch.box_past.device)
    prior = fitted_prior(task.ego, batch.ego_past, 4, scenes)
    given = forecast_boxes(
        task.box, None, batch.box_past, batch.flow_past, None, 4, True, True, prior=prior
    )
    torch.testing.assert_close(forecast.values[:, 1:], given.values[:, 1:], rtol=0, atol=0)
    priors = prior.reshape(4, 4, 20, 2)
    assert torch.equal(priors[0], priors[1]) and not torch.equal(priors[1], priors[2])
    mean = task.ego.norm(task.ego(batch.ego_past).values[:, 0])
    torch.testing.assert_close(priors[:, 0], mean)
    assert (priors[:, 1:] - mean[:, None]).abs().amax() > 1e-3
    task.train()
    drawn = task._fitted_training_prior(batch, validating=False)
    assert torch.equal(drawn[0], drawn[1]) and (drawn - mean).abs().amax() > 1e-3
    torch.testing.assert_close(task._fitted_training_prior(batch, validating=True), mean)
    default, _ = _fitted_ridge_task()
    assert not default.fitted_draws


def test_fitted_prior_draws_is_refused_where_it_cannot_draw():
    from nemo_lab.lit.box_task import BoxTask

    const_vel = {"_target_": "nemo_lab.models.baselines.ConstVelBox", "t_pred": 5}
    with pytest.raises(ValueError, match="fitted_prior must be one of"):
        BoxTask(const_vel, k=1, fitted_prior="sample")
    g = torch.Generator().manual_seed(0)
    box_net = {"_target_": "nemo_lab.models.fol.FOLNet", "image_size": [64, 48], "t_pred": 5}
    box_net |= {"embed_dim": 4, "hidden_dim": 8, "ego_dim": 3, "gaussian": True}
    box_net |= {"dropout": 0.0, "mc_dropout": False}
    ridge = {"_target_": "nemo_lab.models.fitted.RidgeEgo", "t_obs": 4, "t_pred": 5, "dim": 3}
    task = BoxTask(box_net, ridge, k=2, fitted_prior="draws")
    with pytest.raises(ValueError, match="ridge ego draws need the residual covariance"):
        task.forecast(Batch(box_past=_boxes(1, 4, g), ego_past=torch.ones(1, 4, 3)))
