"""Table I: future ego-motion prediction (speed and yaw rate; ADE/FDE in metres via Eq. 7).

About 250 lines because Lightning wants every hook (train, validation, test, calibration,
optimiser) on one class; the maths lives in ``models`` and ``metrics``.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import lightning as L
import torch

from nemo_lab.core.arguments import Bounds
from nemo_lab.core.geometry import path_from_speed_yaw_rate
from nemo_lab.data.batch import Batch
from nemo_lab.lit.common import (
    check_finite,
    curve_results,
    log_training_step,
    optimisers,
    teacher_probability,
    temperature_results,
)
from nemo_lab.metrics import BestOfK, GaussianCalibration, MinErrorCurve
from nemo_lab.metrics.functional import fit_calibration
from nemo_lab.models.forecast import Forecast
from nemo_lab.models.registry import Fraction, Modes, net_from_config

# Metric names in metrics.json per the BestOfK keys (units in the name).
UNITS = {
    "ade": "ade_m",
    "fde": "fde_m",
    "ade_top1": "ade_m_top1",
    "fde_top1": "fde_m_top1",
    "min_fde": "min_fde_m",
}

# Variance floor of the predicted (speed, yaw rate) distribution when scoring it: (0.01 m/s)^2
# and (0.01 rad/s)^2, below what a vehicle's odometry resolves.
EGO_MIN_VARIANCE = 1e-4
CURVE_MAX_K = 20  # minADE / minFDE are also reported for K = 1 .. 20 (stochastic rows)
EGO_METRICS = (
    "ade_m",
    "fde_m",
    "ade_m_top1",
    "fde_m_top1",
    "min_fde_m",
    "nll",
    "coverage_1sigma",
    "coverage_2sigma",
    "temperature",
)


EGO_MONITORS = ("val/ade_m", "val/loss")  # ADE in metres where it exists, else the loss


class EgoTask(L.LightningModule):
    """Trains the ego stream (NLL or MSE) and evaluates best-of-K in metres.

    Built from plain configs (``net``: a ``_target_`` model config with its data-derived sizes;
    ``optimizer``, ``lr_schedule``), which ``save_hyperparameters`` stores: a checkpoint
    rebuilds the task with no run folder. Aleatoric / epistemic come from the model (Gaussian
    head; MC dropout). Training decodes free-running (each step fed the previous mean) unless
    ``teacher_schedule`` = (start, end) gives the probability of feeding the truth, linear over
    the stage's epochs, the own draws fed otherwise (the ``scheduled`` sampler).
    ``odometry="orb"`` has no metric scale: only the loss is reported. ``temperature`` (NLL,
    1-sigma, 2-sigma) scales the predicted standard deviations (``calibrate``, 1 until then).
    ``meta`` records where the task came from (experiment, data, config hash).
    """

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
        super().__init__()
        self.save_hyperparameters()
        self.model = net_from_config(net, "ego.net")
        self.k, self.dt = k, dt
        self.in_metres = odometry == "imu"
        self.aleatoric = bool(getattr(self.model, "gaussian", False))
        self.epistemic = bool(getattr(self.model, "mc_dropout", False))
        self.teacher_schedule = teacher_schedule if self.aleatoric else None
        self.register_buffer("temperature", torch.ones(3))  # see fit_calibration
        self.val_error = BestOfK()
        self.test_error = BestOfK()
        self.test_calibration = GaussianCalibration(min_variance=EGO_MIN_VARIANCE)
        self.test_curve = MinErrorCurve(CURVE_MAX_K)

    @property
    def monitor(self) -> str:
        """What picks the best checkpoint: the paper's metric where it exists."""
        return EGO_MONITORS[0] if self.in_metres else EGO_MONITORS[1]

    @property
    def trainable(self) -> bool:
        return self.hparams.optimizer is not None

    @property
    def learned(self) -> bool:
        return hasattr(self.model, "decoder")

    @property
    def stochastic(self) -> bool:
        """Whether the K modes differ (Gaussian draws or dropout masks of a learned stream)."""
        return self.learned and (self.aleatoric or self.epistemic)

    @property
    def uncertain(self) -> bool:
        """Whether the forecast has a predictive distribution (to score and calibrate)."""
        return self.stochastic or self.aleatoric

    def fit_baseline(self, train: Batch, val: Batch) -> None:
        """A fitted baseline (models/fitted.py) fits on train, chooses on val; else nothing."""
        if hasattr(self.model, "fit"):
            self.model.fit(train.ego_past, train.ego_future, val.ego_past, val.ego_future)

    def forecast(self, past: torch.Tensor, modes: int | None = None) -> Forecast:
        """K modes (or ``modes``) for stochastic rows, one trajectory for deterministic ones."""
        if not self.learned:
            return self.model(past)
        modes = (modes or self.k) if self.stochastic else 1
        return self.model.forecast(self.model(past, modes, sample=self.aleatoric), self.stochastic)

    def path(self, speed_yaw_rate: torch.Tensor) -> torch.Tensor:
        return path_from_speed_yaw_rate(speed_yaw_rate[..., 0], speed_yaw_rate[..., 1], self.dt)

    def fit_normalisation(self, train: Batch) -> None:
        """Normalisation statistics of the training split (they travel in the checkpoint)."""
        if hasattr(self.model, "norm"):
            self.model.norm.fit(torch.cat([train.ego_past, train.ego_future], 1))

    def teacher_prob(self, validating: bool = False) -> float | None:
        """This epoch's probability of feeding the truth (None: free-running on the mean)."""
        if self.teacher_schedule is None:
            return None
        if validating:
            return self.teacher_schedule[1]
        epochs = self.trainer.max_epochs if self._trainer is not None else 1
        return teacher_probability(self.teacher_schedule, self.current_epoch, epochs)

    def rollout(self, past: torch.Tensor, future: torch.Tensor, sample: bool, prob: float | None):
        """The training-time decode: free-running on the mean, or scheduled sampling."""
        if prob is None:
            return self.model(past, sample=sample)
        teacher = self.model.norm(future)
        return self.model(past, sample=True, teacher=teacher, teacher_prob=prob)

    def _loss(self, past: torch.Tensor, future: torch.Tensor, validating: bool) -> torch.Tensor:
        out = self.rollout(past, future, False, self.teacher_prob(validating))
        return self.model.loss(out, future)

    def training_step(self, batch: Batch, batch_idx: int) -> torch.Tensor:
        loss = self._loss(batch.ego_past, batch.ego_future, validating=False)
        check_finite(loss, "ego loss", self.current_epoch, self.global_step)
        log_training_step(self, {"train/loss": loss}, len(batch))
        return loss

    def validation_step(self, batch: Batch, batch_idx: int) -> None:
        past, future = batch.ego_past, batch.ego_future
        loss = self._loss(past, future, validating=True)
        self.log("val/loss", loss, prog_bar=True, batch_size=past.shape[0], sync_dist=True)
        if self.in_metres:
            self.val_error.update(self.path(self.forecast(past).values), self.path(future))

    def on_validation_epoch_end(self) -> None:
        if self.in_metres:
            errors = self.val_error.compute()
            self.log("val/ade_m", errors["ade"], prog_bar=True)
            self.log("val/fde_m", errors["fde"])
            self.val_error.reset()

    def test_step(self, batch: Batch, batch_idx: int) -> None:
        past, future = batch.ego_past, batch.ego_future
        if not self.in_metres:
            return
        forecast = self.forecast(past)
        scores = forecast.mode_scores(EGO_MIN_VARIANCE)
        paths, truth = self.path(forecast.values), self.path(future)
        self.test_error.update(paths, truth, scores=scores, group=batch.video)
        predictive = forecast.predictive(0)
        if predictive is not None:
            mean, cov = predictive
            self.test_calibration.update(mean, cov, future, self.temperature)
        if self.stochastic:
            self.test_curve.update(
                self.path(self.forecast(past, CURVE_MAX_K).values), self.path(future)
            )

    def on_test_epoch_end(self) -> None:
        """The test metrics reach the loggers too (CSV, TensorBoard, ...)."""
        results = self.test_results()
        values = {f"test/{k}": v for k, v in results.items() if isinstance(v, float)}
        if values:
            self.log_dict(values)

    def test_results(self) -> dict[str, float | None]:
        """``ade_m, fde_m, nll, coverage_1sigma, coverage_2sigma`` (None where undefined)."""
        out: dict[str, float | None] = dict.fromkeys(EGO_METRICS)
        if not self.in_metres or not self.test_error.update_called:
            return out
        errors = self.test_error.compute()
        out["ade_m"], out["fde_m"] = float(errors["ade"]), float(errors["fde"])
        out["ade_m_top1"], out["fde_m_top1"] = float(errors["ade_top1"]), float(errors["fde_top1"])
        out["min_fde_m"] = float(errors["min_fde"])
        if self.test_calibration.update_called:
            out.update({k: float(v) for k, v in self.test_calibration.compute().items()})
            out["temperature"] = temperature_results(self.temperature)
        return out

    @torch.no_grad()
    def calibrate(self, loader: Any) -> None:
        """Fit the three scales of ``fit_calibration`` on ``loader`` (the validation split): NLL,
        1-sigma and 2-sigma ellipse; no-op without uncertainty."""
        if not (self.in_metres and self.uncertain):
            return
        self.eval()
        parts = []
        for batch in loader:
            mean, cov = self.forecast(batch.ego_past).predictive(0)
            parts.append((mean, cov, batch.ego_future))
        mean, cov, target = (torch.cat(p) for p in zip(*parts, strict=True))
        self.temperature.copy_(torch.tensor(fit_calibration(mean, cov, target, EGO_MIN_VARIANCE)))

    def set_videos(self, names: list[str]) -> None:
        """Break the test metrics down by video (``metrics.json``: ``per_video``)."""
        self.video_names = list(names)
        self.test_error = BestOfK(with_iou=False, groups=len(names))

    def per_video(self) -> dict[str, dict[str, float]] | None:
        """Per test video: its windows and its metrics (None unless ``set_videos`` was called)."""
        if not getattr(self, "video_names", None) or not self.test_error.update_called:
            return None
        parts = self.test_error.by_group()
        out = {}
        for i, name in enumerate(self.video_names):
            count = int(parts["count"][i])
            if count:
                values = {
                    UNITS.get(k, k): round(float(v[i]), 4) for k, v in parts.items() if k != "count"
                }
                out[name] = {"windows": count, **values}
        return out

    def test_curve_results(self) -> dict[str, list[float]] | None:
        """minADE / minFDE (m) for K = 1 .. 20, or None for deterministic rows."""
        return curve_results(self.test_curve, 5)

    def configure_optimizers(self):
        hp = self.hparams
        return optimisers([("ego", self.model, hp.optimizer, hp.lr_schedule)])
