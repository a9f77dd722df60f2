"""The Gaussian module against torch.distributions, Eq. 4 on known samples, and numerical safety."""

from __future__ import annotations

import math

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from nemo_lab.core.gaussian import Bivariate, mixture_moments


def test_nll_matches_multivariate_normal():
    torch.manual_seed(0)
    raw = torch.randn(200, 5)
    dist = Bivariate.from_raw(raw)
    y = torch.randn(200, 2) * 2
    reference = torch.distributions.MultivariateNormal(dist.mu, covariance_matrix=dist.covariance())
    torch.testing.assert_close(dist.nll(y), -reference.log_prob(y), rtol=1e-4, atol=1e-4)
    moments = Bivariate.from_moments(dist.mu.double(), dist.covariance().double())
    torch.testing.assert_close(
        moments.nll(y.double()).float(), -reference.log_prob(y), rtol=1e-4, atol=1e-4
    )


def test_samples_have_requested_mean_and_covariance():
    torch.manual_seed(1)
    dist = Bivariate(torch.tensor([1.0, -2.0]), torch.tensor([0.5, 2.0]), torch.tensor(0.7))
    draws = Bivariate(
        dist.mu.expand(200_000, 2), dist.sigma.expand(200_000, 2), dist.rho.expand(200_000)
    ).sample()
    torch.testing.assert_close(draws.mean(0), dist.mu, atol=0.02, rtol=0)
    torch.testing.assert_close(torch.cov(draws.T), dist.covariance(), atol=0.03, rtol=0.02)


def test_eq4_on_known_samples():
    means = torch.tensor([[[1.0, 0.0]], [[3.0, 2.0]]]).permute(1, 0, 2)  # (1, N=2, 2)
    covs = torch.stack([torch.eye(2), 3 * torch.eye(2)]).unsqueeze(0)  # (1, 2, 2, 2)
    mu, total = mixture_moments(means, covs, dim=1)
    torch.testing.assert_close(mu, torch.tensor([[2.0, 1.0]]))
    # E[y y^T] - mu mu^T = [[1, 1], [1, 1]]; mean aleatoric = 2 I.
    torch.testing.assert_close(total, torch.tensor([[[3.0, 1.0], [1.0, 3.0]]]))
    _, epistemic_only = mixture_moments(means, None, dim=1)
    torch.testing.assert_close(epistemic_only, torch.tensor([[[1.0, 1.0], [1.0, 1.0]]]))


def test_eq4_of_nearly_equal_modes_far_from_the_origin_stays_a_covariance():
    """Ten modes of a box centre at (1500, 900) px that differ by a few hundredths of a pixel
    along one line (float32, as the models give them): the spread is positive semi-definite
    and the NLL of a point off that line is finite and what float64 gives."""
    torch.manual_seed(2)
    spread = torch.randn(1, 10, 1) * 0.03
    means = torch.tensor([1500.0, 900.0]) + spread * torch.tensor([0.8, 0.6])
    mu, total = mixture_moments(means.float(), None, dim=1)
    assert torch.linalg.eigvalsh(total.double()).min() >= -1e-9
    exact = mixture_moments(means.double(), None, dim=1)[1]
    torch.testing.assert_close(total.double(), exact, atol=1e-6, rtol=1e-3)
    target = mu.double() + torch.tensor([[3.0, -4.0]])
    nll = Bivariate.from_moments(mu.double(), total.double(), 1.0).nll(target)
    reference = Bivariate.from_moments(mu.double(), exact, 1.0).nll(target)
    assert torch.isfinite(nll).all()
    torch.testing.assert_close(nll, reference, atol=1e-4, rtol=1e-5)


def test_beta_nll_weights_each_point_by_its_spread_without_its_gradient():
    sigma = torch.tensor([[0.5, 2.0], [3.0, 0.1]], requires_grad=True)
    rho = torch.tensor([0.3, -0.6])
    y = torch.tensor([[1.0, -1.0], [0.5, 0.2]])
    dist = Bivariate(torch.zeros(2, 2), sigma, rho)
    assert torch.equal(dist.weighted_nll(y, 0.0), dist.nll(y))
    spread = (sigma.prod(-1) * torch.sqrt(1 - rho**2)).detach()
    weighted = dist.weighted_nll(y, 0.5)
    torch.testing.assert_close(weighted, dist.nll(y) * spread**0.5)
    (grad,) = torch.autograd.grad(weighted.sum(), sigma)
    (plain,) = torch.autograd.grad((dist.nll(y) * spread**0.5).sum(), sigma)
    torch.testing.assert_close(grad, plain)  # the weight is a constant of the step


finite = st.floats(allow_nan=False, allow_infinity=False, width=32)


@settings(max_examples=200, deadline=None)
@given(
    mu=st.tuples(finite, finite).filter(lambda t: all(abs(v) < 1e6 for v in t)),
    log_sigma=st.tuples(st.floats(-50, 50), st.floats(-50, 50)),
    rho_raw=st.floats(-50, 50),
    residual=st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6)),
)
def test_nll_and_gradient_finite_everywhere(mu, log_sigma, rho_raw, residual):
    raw = torch.tensor([[*mu, *log_sigma, rho_raw]], dtype=torch.float64, requires_grad=True)
    y = torch.tensor([[mu[0] + residual[0], mu[1] + residual[1]]], dtype=torch.float64)
    loss = Bivariate.from_raw(raw).nll(y).sum()
    loss.backward()
    assert math.isfinite(loss.item())
    assert torch.isfinite(raw.grad).all()
