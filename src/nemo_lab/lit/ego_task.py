"""Table I: future ego-motion prediction (speed and yaw rate; ADE/FDE in metres via Eq. 7)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

import torch

from nemo_lab.core.arguments import Bounds
from nemo_lab.core.gaussian import mixture_moments
from nemo_lab.core.geometry import path_from_speed_yaw_rate
from nemo_lab.data.batch import Batch
from nemo_lab.data.recording import FRAME_INTERVAL_S
from nemo_lab.lit.common import own_training_settings
from nemo_lab.lit.task import ForecastTask, stream_monitor
from nemo_lab.metrics.classes import Pair, Scored
from nemo_lab.models.forecast import Forecast
from nemo_lab.models.registry import Fraction, Modes, net_from_config

# top-1 ADE in metres where it exists, else the loss
EGO_MONITORS = (stream_monitor("ego"), "val/loss")


class EgoTask(ForecastTask):
    """Trains the ego stream (NLL or MSE) and evaluates best-of-K in metres.

    Built from plain configs (``net``: a ``_target_`` model config with its data-derived sizes;
    ``optimizer``, ``lr_schedule``), which ``save_hyperparameters`` stores: a checkpoint
    rebuilds the task with no run folder. Aleatoric / epistemic come from the model (Gaussian
    head; MC dropout). Training decodes free-running (each step fed the previous mean) unless
    ``teacher_schedule`` = (start, end) gives the probability of feeding the truth, linear over
    the stage's epochs, the own draws fed otherwise (the ``scheduled`` sampler).
    ``odometry="orb"`` has no metric scale: only the loss is reported. ``meta`` records where
    the task came from (experiment, data, config hash).
    """

    stream = "ego"
    loss_name = "ego loss"
    PAIR_NAMES = ("path",)

    def __init__(
        self,
        net: dict[str, Any],
        *,
        k: Modes,
        masks: Modes | None = None,
        draws: bool = True,
        predictive_first: bool = False,
        dt: Annotated[float, Bounds(*FRAME_INTERVAL_S)],
        odometry: Literal["imu", "orb"] = "imu",
        optimizer: dict[str, Any] | None = None,
        lr_schedule: dict[str, Any] | None = None,
        teacher_schedule: list[Fraction] | None = None,
        meta: dict[str, Any] | None = None,
    ):
        model = net_from_config(net, "ego.net")
        optimizer, lr_schedule = own_training_settings(model, optimizer, lr_schedule)
        aleatoric = bool(getattr(model, "gaussian", False))
        super().__init__(k, teacher_schedule if aleatoric else None, model.t_pred)
        self.save_hyperparameters()
        self.model = model
        self.dt = dt
        # Draws of (speed, yaw rate) that share one noise over a mode's steps (the per-mode
        # sampler, the errors' Gaussian) or not (per-step, scheduled): how the path spreads.
        self.shared_noise = getattr(model, "sampler", "per_mode") == "per_mode"
        self.in_metres = odometry == "imu"
        self.aleatoric = aleatoric
        self.epistemic = bool(getattr(model, "mc_dropout", False))
        self.multimodal = bool(getattr(model, "multimodal", False))
        self.use_mode_settings(masks, draws, predictive_first)

    @property
    def monitor(self) -> str:
        """What picks the best checkpoint: the paper's metric where it exists."""
        return EGO_MONITORS[0] if self.in_metres else EGO_MONITORS[1]

    @property
    def learned(self) -> bool:
        return self.model.kind == "network"

    @property
    def trains(self) -> bool:
        return self.learned and self.hparams.optimizer is not None

    @property
    def modes_differ(self) -> bool:
        """Whether the K modes differ (Gaussian draws, dropout masks or mixture components of
        a learned stream)."""
        return self.learned and (self.aleatoric or self.epistemic or self.multimodal)

    @property
    def scores_anything(self) -> bool:
        return self.in_metres

    @property
    def differs_without_draws(self) -> bool:
        return self.learned and (self.epistemic or self.multimodal)

    def nets(self) -> dict[str, torch.nn.Module]:
        return {"ego": self.model}

    def fit_data(self, train: Batch, val: Batch) -> None:
        """Normalisation statistics of the training split (they travel in the checkpoint); a
        fitted baseline fits on train and chooses on val."""
        if self.model.kind == "network":
            self.model.norm.fit(torch.cat([train.ego_past, train.ego_future], 1))
        elif self.model.kind == "fitted":
            self.model.fit(train, val)

    def forecast(self, batch: Batch, modes: int | None = None) -> Forecast:
        """K modes (or ``modes``) for rows whose modes differ, one trajectory for the others."""
        past = batch.ego_past
        if not self.learned:
            return self.model(past)
        modes = (modes or self.k) if self.modes_differ else 1
        out = self.model(past, modes, sample=self.aleatoric and self.draws)
        return self.first_guess(self.model.to_forecast(out, self.modes_differ))

    def path(self, speed_yaw_rate: torch.Tensor) -> torch.Tensor:
        return path_from_speed_yaw_rate(speed_yaw_rate[..., 0], speed_yaw_rate[..., 1], self.dt)

    def forecast_target(self, batch: Batch) -> torch.Tensor:
        return batch.ego_future

    def path_distribution(self, forecast: Forecast) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Each mode's mean path (B, K, T, 2) and, for a forecast with covariances, its
        covariance on the path (B, K, T, 2, 2): the (speed, yaw rate) normal of every step
        carried through Eq. 7 to first order (its Jacobian), so the distribution is scored on
        the path ADE scores, in metres."""
        paths = self.path(forecast.means)
        if forecast.covs is None:
            return paths, None
        means = forecast.means.double()
        chol = torch.linalg.cholesky(
            forecast.covs[..., 0, :, :].double() + 1e-12 * torch.eye(2, dtype=torch.float64)
        )
        steps = means.shape[2]
        if self.shared_noise:  # one noise a mode: two directions move every step at once
            shape = (*means.shape[:2], 1, 2, 1)
        else:  # a noise a step: each step's two directions on their own
            shape = (*means.shape[:2], steps, 2, 1)

        def path_of(noise: torch.Tensor) -> torch.Tensor:
            return self.path(means + (chol @ noise).squeeze(-1))

        zero = torch.zeros(shape, dtype=torch.float64)
        cov = torch.zeros(*means.shape[:3], 2, 2, dtype=torch.float64)
        for index in range(zero[0, 0].numel()):
            direction = torch.zeros_like(zero)
            direction.view(*shape[:2], -1)[..., index] = 1.0
            _, change = torch.func.jvp(path_of, (zero,), (direction,))
            cov = cov + change[..., :, None] * change[..., None, :]
        return paths, cov.to(forecast.means)

    def scored(self, batch: Batch, forecast: Forecast, rank: bool = True) -> Scored | None:
        """Paths in metres (Eq. 7), and the predictive distribution on them: the modes' paths
        and their own normals on the path, Eq. 4 over the modes."""
        if not self.in_metres:
            return None
        target = self.path(batch.ego_future)
        pairs = ()
        if forecast.has_distribution:
            mode_means, mode_covs = self.path_distribution(forecast)
            mean, cov = mixture_moments(mode_means, mode_covs, 1, forecast.probabilities)
            temperature = float(self.temperature[0])
            pairs = (Pair(mean, cov, target, temperature, mode_means, mode_covs),)
        return Scored(
            paths=self.path(forecast.values),
            target=target,
            scores=forecast.mode_scores(self.min_variance) if rank else None,
            pairs=pairs,
            group=batch.video,
            probabilities=forecast.probabilities,
            dt=self.dt,
        )

    def rollout(self, past: torch.Tensor, future: torch.Tensor, sample: bool, prob: float | None):
        """The training-time decode: free-running on the mean, or scheduled sampling."""
        if prob is None:
            return self.model(past, sample=sample)
        teacher = self.model.norm(future)
        return self.model(past, sample=True, teacher=teacher, teacher_prob=prob)

    def decode_loss(self, batch: Batch, validating: bool) -> tuple[torch.Tensor, dict]:
        past, future = batch.ego_past, batch.ego_future
        out = self.rollout(past, future, False, self.teacher_prob(validating))
        return self.model.loss(out, future), {}

    def optimiser_groups(self) -> list[tuple[str, torch.nn.Module, Any, Any]]:
        hp = self.hparams
        return [("ego", self.model, hp.optimizer, hp.lr_schedule)]
