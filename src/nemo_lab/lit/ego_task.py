"""Table I: future ego-motion prediction (speed and yaw rate; ADE/FDE in metres via Eq. 7)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

import torch

from nemo_lab.core.arguments import Bounds
from nemo_lab.core.geometry import path_from_speed_yaw_rate
from nemo_lab.data.batch import Batch
from nemo_lab.lit.task import ForecastTask
from nemo_lab.metrics.classes import Pair, Scored
from nemo_lab.models.forecast import Forecast
from nemo_lab.models.registry import Fraction, Modes, net_from_config

EGO_MONITORS = ("val/ade_m", "val/loss")  # ADE in metres where it exists, else the loss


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

    def __init__(
        self,
        net: dict[str, Any],
        *,
        k: Modes,
        dt: Annotated[float, Bounds(1e-4, 60.0)],
        odometry: Literal["imu", "orb"] = "imu",
        optimizer: dict[str, Any] | None = None,
        lr_schedule: dict[str, Any] | None = None,
        teacher_schedule: list[Fraction] | None = None,
        meta: dict[str, Any] | None = None,
    ):
        model = net_from_config(net, "ego.net")
        aleatoric = bool(getattr(model, "gaussian", False))
        super().__init__(k, teacher_schedule if aleatoric else None)
        self.save_hyperparameters()
        self.model = model
        self.dt = dt
        self.in_metres = odometry == "imu"
        self.aleatoric = aleatoric
        self.epistemic = bool(getattr(model, "mc_dropout", False))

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
        """Whether the K modes differ (Gaussian draws or dropout masks of a learned stream)."""
        return self.learned and (self.aleatoric or self.epistemic)

    @property
    def has_distribution(self) -> bool:
        """Whether the forecast has a predictive distribution (to score and calibrate)."""
        return self.in_metres and (self.modes_differ or self.aleatoric)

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
        out = self.model(past, modes, sample=self.aleatoric)
        return self.model.to_forecast(out, self.modes_differ)

    def path(self, speed_yaw_rate: torch.Tensor) -> torch.Tensor:
        return path_from_speed_yaw_rate(speed_yaw_rate[..., 0], speed_yaw_rate[..., 1], self.dt)

    def scored(self, batch: Batch, forecast: Forecast, rank: bool = True) -> Scored | None:
        """Paths in metres (Eq. 7); the predictive distribution of (speed, yaw rate)."""
        if not self.in_metres:
            return None
        pairs = ()
        predictive = forecast.predictive(0)
        if predictive is not None:
            mean, cov = predictive
            temperature = tuple(float(t) for t in self.temperature[0])
            pairs = (Pair(mean, cov, batch.ego_future, temperature),)
        return Scored(
            paths=self.path(forecast.values),
            target=self.path(batch.ego_future),
            scores=forecast.mode_scores(self.min_variance) if rank else None,
            pairs=pairs,
            group=batch.video,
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
