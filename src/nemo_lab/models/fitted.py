"""Baselines fitted without gradient descent, the ones a user would try before a network:

- ``RidgeBox``: ridge regression from the past boxes, expressed relative to the last observed
  box (centre and size, over the image size), to the future offsets from it; closed form, the
  regularisation chosen on the validation split (lowest centre ADE). ``RidgeEgo``: the same
  from the past speed and yaw rate (relative to the last) to the future ones; its mean path, or
  draws of its residual Gaussian around it, can be a box stream's ego prior (``rnn_ae_ridge``).
- ``KalmanBox``: a constant-velocity Kalman filter per coordinate (centre x, y; width,
  height), white-noise acceleration; its process and measurement noise, one pair for the
  centre and one for the size, tuned on the training split (lowest mean squared error of the
  forecast), then filtering the observed frames and predicting ahead.
Each predicts a Gaussian per step (ridge: the training residuals' covariance per step; Kalman:
its own predictive covariance), so NLL, coverage and calibration apply to them as to the rows.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Annotated

import torch
from torch import nn

from nemo_lab.core.arguments import Bounds
from nemo_lab.core.geometry import xyxy_to_cxcywh
from nemo_lab.models.baselines import floor_size
from nemo_lab.models.forecast import Forecast
from nemo_lab.models.layers import Standardizer, constant_features
from nemo_lab.models.registry import Pixels, Steps, register_net
from nemo_lab.models.residuals import ResidualGaussian

if TYPE_CHECKING:
    from nemo_lab.data.batch import Batch

LAMBDAS = tuple(10.0**e for e in range(-6, 3))  # ridge penalties tried on validation
NOISES = tuple(10.0 ** (e / 2) for e in range(-24, -5))  # Kalman q and r tried, normalised^2
F64 = torch.float64
MAX_TUNING_WINDOWS = 8000  # the Kalman noise search uses at most this many training windows


def ridge(x: torch.Tensor, y: torch.Tensor, penalty: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Weights (F, O) minimising |y - (x / s) W|^2 + penalty n |W|^2, and the feature scale s
    (F,), each feature's root mean square (so one penalty grid fits any units).

    No intercept, on purpose: features and targets are relative to the last observation, so
    "no change so far" predicts no change. An intercept learns the training windows' mean
    motion and adds it to every window, static tracks included (on KITTI it costs 2.6 px ADE and
    0.3 FIOU on sequences 0014-0017).
    """
    x, y = x.double(), y.double()
    scale = x.pow(2).mean(0).sqrt().clamp_min(1e-12)
    xs = x / scale
    gram = xs.T @ xs + penalty * x.shape[0] * torch.eye(x.shape[1], dtype=x.dtype)
    return torch.linalg.solve(gram, xs.T @ y), scale


def _pair_covariances(residual: torch.Tensor) -> torch.Tensor:
    """Per-step second moment (T, P, 2, 2) of residuals (N, T, 2P), not centred: without an
    intercept the residuals' mean is part of the forecast's error."""
    n, steps, width = residual.shape
    pairs = residual.reshape(n, steps, width // 2, 2)
    return torch.einsum("ntpi,ntpj->tpij", pairs, pairs) / max(1, n)


@register_net
class RidgeBox(nn.Module):
    kind = "fitted"
    gaussian = True  # it predicts a Gaussian (the residual covariance), see the module docstring

    def __init__(self, t_obs: Steps, t_pred: Steps, image_size: tuple[Pixels, Pixels]):
        super().__init__()
        self.t_obs, self.t_pred = t_obs, t_pred
        width, height = image_size
        self.register_buffer("scale", torch.tensor([width, height, width, height], dtype=F64))
        features = 4 * (t_obs - 1)
        self.register_buffer("weight", torch.zeros(features, 4 * t_pred, dtype=torch.float64))
        self.register_buffer("feature_scale", torch.ones(features, dtype=torch.float64))
        self.register_buffer("residual_cov", torch.zeros(t_pred, 2, 2, 2, dtype=torch.float64))
        self.register_buffer("penalty", torch.zeros((), dtype=torch.float64))

    def _features(self, box_past: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        boxes = xyxy_to_cxcywh(box_past.double()) / self.scale
        last = boxes[:, -1:]
        return (boxes[:, :-1] - last).flatten(1), last

    def _targets(self, box_past: torch.Tensor, box_future: torch.Tensor) -> torch.Tensor:
        _, last = self._features(box_past)
        return (xyxy_to_cxcywh(box_future.double()) / self.scale - last).flatten(1)

    def fit(self, train: Batch, val: Batch) -> None:
        """Closed form on ``train``; the penalty with the lowest centre ADE on ``val``."""
        x, _ = self._features(train.box_past)
        y = self._targets(train.box_past, train.box_future)
        xv, _ = self._features(val.box_past)
        yv = self._targets(val.box_past, val.box_future).reshape(-1, self.t_pred, 4)
        best = None
        for penalty in LAMBDAS:
            weight, scale = ridge(x, y, penalty)
            pred = (xv / scale @ weight).reshape(-1, self.t_pred, 4)
            error = ((pred - yv)[..., :2] * self.scale[:2]).norm(dim=-1).mean().item()
            if best is None or error < best[0]:
                best = (error, penalty, weight, scale)
        _, penalty, weight, scale = best
        self.weight.copy_(weight)
        self.feature_scale.copy_(scale)
        self.penalty.fill_(penalty)
        residual = (y - x / scale @ weight).reshape(-1, self.t_pred, 4) * self.scale
        self.residual_cov.copy_(_pair_covariances(residual))

    def forward(self, box_past: torch.Tensor) -> Forecast:
        features, last = self._features(box_past)
        offsets = (features / self.feature_scale @ self.weight).reshape(-1, self.t_pred, 4)
        values = floor_size((last + offsets) * self.scale).float()[:, None]
        covs = self.residual_cov.float().expand(values.shape[0], 1, -1, -1, -1, -1)
        return Forecast(values, values, covs.contiguous(), modes_differ=False)


@register_net
class RidgeEgo(nn.Module):
    kind = "fitted"
    gaussian = True

    def __init__(self, t_obs: Steps, t_pred: Steps, dim: Annotated[int, Bounds(1, 16)] = 2):
        super().__init__()
        self.t_obs, self.t_pred, self.dim = t_obs, t_pred, dim
        self.register_buffer("weight", torch.zeros(dim * (t_obs - 1), dim * t_pred, dtype=F64))
        self.register_buffer("feature_scale", torch.ones(dim * (t_obs - 1), dtype=F64))
        self.register_buffer("spread", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("residual_cov", torch.zeros(t_pred, 1, 2, 2, dtype=torch.float64))
        self.register_buffer("penalty", torch.zeros((), dtype=torch.float64))

    def _features(self, past: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        past = past.double() / self.spread
        last = past[:, -1:]
        return (past[:, :-1] - last).flatten(1), last

    def fit(self, train: Batch, val: Batch) -> None:
        """Closed form on train; the penalty with the lowest validation squared error of the
        future speed and yaw rate (each over its training spread)."""
        train_past, train_future = train.ego_past, train.ego_future
        val_past, val_future = val.ego_past, val.ego_future
        spread = torch.cat([train_past, train_future], 1).double().flatten(0, 1).std(0)
        constant = constant_features(spread, "ridge ego odometry")  # its target change is 0
        self.spread.copy_(torch.where(constant, torch.ones_like(spread), spread))
        x, last = self._features(train_past)
        y = (train_future.double() / self.spread - last).flatten(1)
        xv, lastv = self._features(val_past)
        yv = (val_future.double() / self.spread - lastv).flatten(1)
        best = None
        for penalty in LAMBDAS:
            weight, scale = ridge(x, y, penalty)
            error = (xv / scale @ weight - yv).pow(2).mean().item()
            if best is None or error < best[0]:
                best = (error, penalty, weight, scale)
        _, penalty, weight, scale = best
        self.weight.copy_(weight)
        self.feature_scale.copy_(scale)
        self.penalty.fill_(penalty)
        residual = (y - x / scale @ weight).reshape(-1, self.t_pred, self.dim) * self.spread
        if self.dim == 2:
            self.residual_cov.copy_(_pair_covariances(residual))

    @property
    def norm(self) -> Standardizer:
        """Odometry in units of its training spread (uncentred): what a box stream that takes
        this forecast as its prior reads it, the true and a held ego future in."""
        norm = Standardizer(self.dim).to(self.spread.device)
        norm.std.copy_(self.spread)
        return norm

    def forward(self, past: torch.Tensor) -> Forecast:
        features, last = self._features(past)
        change = (features / self.feature_scale @ self.weight).reshape(-1, self.t_pred, self.dim)
        values = ((last + change) * self.spread).float()[:, None]
        covs = None
        if self.dim == 2:
            covs = self.residual_cov.float().expand(values.shape[0], 1, -1, -1, -1, -1).contiguous()
        return Forecast(values, values, covs, modes_differ=False)

    def residual_draws(self, past: torch.Tensor, modes: int) -> torch.Tensor:
        """``modes`` futures (B, modes, T, 2) of each row: the mean path (draw 0) and coherent
        draws of the training residuals' Gaussian around it, one standard-normal pair per draw
        shared by all steps (the residual rows' guesses): noisy ego priors from a forecaster
        with no sampler of its own."""
        if self.dim != 2:
            raise ValueError(
                f"ridge ego draws need the residual covariance of speed and yaw rate (dim 2), "
                f"got dim {self.dim}: use ego/odometry=imu or box.task.fitted_prior=mean"
            )
        gaussian = ResidualGaussian(self.t_pred, pairs=1, drawn=1).to(self.spread.device)
        jitter = 1e-9 * torch.eye(2, dtype=self.residual_cov.dtype, device=self.spread.device)
        gaussian.chol.copy_(torch.linalg.cholesky(self.residual_cov + jitter))
        return gaussian.draws(self(past).values, modes, torch.ones(1, device=past.device))


def _kalman_gains(q: float, r: float, observed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The gain (observed - 1, 2) of each update and the state covariance (2, 2) after the last
    (they do not depend on the data: one recursion serves every window)."""
    transition = torch.tensor([[1.0, 1.0], [0.0, 1.0]], dtype=torch.float64)
    noise = q * torch.tensor([[1 / 3, 1 / 2], [1 / 2, 1.0]], dtype=torch.float64)
    cov = torch.diag(torch.tensor([r, 1.0], dtype=torch.float64))
    gains = []
    for _ in range(observed - 1):
        cov = transition @ cov @ transition.T + noise
        gain = cov[:, 0] / (cov[0, 0] + r)
        cov = cov - gain[:, None] * cov[0][None, :]
        gains.append(gain)
    return torch.stack(gains), cov


def _kalman_forecast(
    z: torch.Tensor, q: float, r: float, steps: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean (N, steps) and variance (steps,) of the next ``steps`` measurements of each row of
    ``z`` (N, observed) under a constant-velocity filter with noises ``q``, ``r``."""
    gains, cov = _kalman_gains(q, r, z.shape[1])
    position, velocity = z[:, 0], torch.zeros_like(z[:, 0])
    for t in range(1, z.shape[1]):
        position, velocity = position + velocity, velocity
        innovation = z[:, t] - position
        position = position + gains[t - 1, 0] * innovation
        velocity = velocity + gains[t - 1, 1] * innovation
    transition = torch.tensor([[1.0, 1.0], [0.0, 1.0]], dtype=torch.float64)
    noise = q * torch.tensor([[1 / 3, 1 / 2], [1 / 2, 1.0]], dtype=torch.float64)
    means, variances = [], []
    for _ in range(steps):
        position = position + velocity
        cov = transition @ cov @ transition.T + noise
        means.append(position)
        variances.append(cov[0, 0] + r)
    return torch.stack(means, 1), torch.stack(variances)


@register_net
class KalmanBox(nn.Module):
    kind = "fitted"
    gaussian = True

    def __init__(self, t_pred: Steps, image_size: tuple[Pixels, Pixels]):
        super().__init__()
        self.t_pred = t_pred
        width, height = image_size
        self.register_buffer("scale", torch.tensor([width, height, width, height], dtype=F64))
        self.register_buffer("noise", torch.full((2, 2), 1e-6, dtype=torch.float64))  # (q, r)

    def _coordinates(self, boxes: torch.Tensor) -> torch.Tensor:
        return xyxy_to_cxcywh(boxes.double()) / self.scale

    def fit(self, train: Batch, val: Batch) -> None:
        """Grid search of (q, r) for the centre and for the size: the lowest mean squared
        error of the forecast over the training windows (at most ``MAX_TUNING_WINDOWS``); the
        validation split is not needed (the filter has no penalty to choose)."""
        count = train.box_past.shape[0]
        pick = torch.linspace(0, count - 1, min(count, MAX_TUNING_WINDOWS)).long()
        past = self._coordinates(train.box_past[pick])
        future = self._coordinates(train.box_future[pick])
        for group, dims in enumerate(((0, 1), (2, 3))):
            z = past[..., dims].permute(0, 2, 1).reshape(-1, past.shape[1])
            truth = future[..., dims].permute(0, 2, 1).reshape(-1, future.shape[1])
            best = None
            for q in NOISES:
                for r in NOISES:
                    mean, _ = _kalman_forecast(z, q, r, self.t_pred)
                    error = (mean - truth).pow(2).mean().item()
                    if math.isfinite(error) and (best is None or error < best[0]):
                        best = (error, q, r)
            self.noise[group, 0], self.noise[group, 1] = best[1], best[2]

    def forward(self, box_past: torch.Tensor) -> Forecast:
        past = self._coordinates(box_past)
        means, variances = [], []
        for coord in range(4):
            q, r = self.noise[coord // 2].tolist()
            mean, var = _kalman_forecast(past[..., coord], q, r, self.t_pred)
            means.append(mean)
            variances.append(var * self.scale[coord] ** 2)
        values = floor_size(torch.stack(means, -1) * self.scale).float()[:, None]
        var = torch.stack(variances, -1).float()  # (T, 4)
        covs = torch.zeros(values.shape[0], 1, self.t_pred, 2, 2, 2)
        for pair in range(2):
            covs[..., pair, 0, 0] = var[:, 2 * pair]
            covs[..., pair, 1, 1] = var[:, 2 * pair + 1]
        return Forecast(values, values, covs, modes_differ=False)
