"""Table II: future object localisation, optionally conditioned on the ego stream (joint).

Longer than 250 lines on purpose: it is one LightningModule, and Lightning wants the train,
validation, test and calibration hooks and the optimiser on the one class; the maths lives in
``models`` and ``metrics``, what is left here is wiring of the two streams per hook.
"""

from __future__ import annotations

from typing import Any

import lightning as L
import torch

from nemo_lab.core.geometry import xyxy_to_cxcywh
from nemo_lab.data.batch import Batch
from nemo_lab.lit.common import (
    check_finite,
    curve_results,
    log_training_step,
    optimisers,
    teacher_probability,
    temperature_results,
)
from nemo_lab.lit.ego_task import CURVE_MAX_K
from nemo_lab.metrics import BestOfK, GaussianCalibration, MinErrorCurve
from nemo_lab.metrics.functional import fit_calibration
from nemo_lab.models.forecast import Forecast
from nemo_lab.models.nemo import forecast_boxes
from nemo_lab.models.registry import Fraction, LossWeight, Modes, net_from_config

# Metric names in metrics.json per the BestOfK keys (units in the name).
UNITS = {
    "ade": "ade_px",
    "fde": "fde_px",
    "ade_top1": "ade_px_top1",
    "fde_top1": "fde_px_top1",
    "min_fde": "min_fde_px",
}

# Variance floor of the predicted box distribution when scoring it: one square pixel, the
# resolution of the labels, so a collapsed covariance cannot make the NLL unbounded.
BOX_MIN_VARIANCE_PX2 = 1.0


class BoxTask(L.LightningModule):
    """Trains the box stream jointly with a (pre-trained) ego stream:
    loss = ego_weight * ego loss + box_weight * box loss (paper: 0.2 and 1.0), each stream with
    its own learning-rate schedule. Ego mode k conditions box mode k at test.

    Built from plain configs like ``EgoTask`` (``box_net``, ``ego_net`` or None for rows
    without an ego prior, their optimizers and lr schedules), stored by
    ``save_hyperparameters``. Only the box net draws from the random stream when built (its
    initialisation depends on the seed set before this task is made); the ego net's weights come
    from the ego stage or a checkpoint. Both streams decode in training as in the ego stage:
    the mean fed back, or scheduled sampling (``teacher_schedule``) for Gaussian heads; the box
    decoder is conditioned on the ego stream's draws (the noisy prior) from that same rollout.
    ``temperature`` (centre, size) x (NLL, 1-sigma, 2-sigma) scales the predicted standard
    deviations (``calibrate``, fitted on validation; 1 until then).
    """

    def __init__(
        self,
        box_net: dict[str, Any],
        ego_net: dict[str, Any] | None = None,
        *,
        k: Modes,
        box_optimizer: dict[str, Any] | None = None,
        box_lr_schedule: dict[str, Any] | None = None,
        ego_optimizer: dict[str, Any] | None = None,
        ego_lr_schedule: dict[str, Any] | None = None,
        ego_weight: LossWeight = 0.2,
        box_weight: LossWeight = 1.0,
        teacher_schedule: list[Fraction] | None = None,
        meta: dict[str, Any] | None = None,
    ):
        super().__init__()
        self.save_hyperparameters()
        self.box = net_from_config(box_net, "box.net")
        self.ego = None
        if ego_net is not None:
            with torch.random.fork_rng(devices=[]):  # its weights come from the ego stage
                self.ego = net_from_config(ego_net, "ego.net")
        self.k = k
        self.box_aleatoric = bool(getattr(self.box, "gaussian", False))
        self.box_epistemic = bool(getattr(self.box, "mc_dropout", False))
        self.ego_aleatoric = self.ego is not None and self.ego.gaussian
        self.ego_epistemic = self.ego is not None and self.ego.mc_dropout
        self.ego_weight, self.box_weight = ego_weight, box_weight
        self.teacher_schedule = teacher_schedule
        self.register_buffer("temperature", torch.ones(2, 3))  # centre, size x fit_calibration
        self.val_error = BestOfK(with_iou=True)
        self.test_error = BestOfK(with_iou=True)
        self.test_centre = GaussianCalibration(min_variance=BOX_MIN_VARIANCE_PX2)
        self.test_size = GaussianCalibration(min_variance=BOX_MIN_VARIANCE_PX2)
        self.test_curve = MinErrorCurve(CURVE_MAX_K)
        self.data_scale: torch.Tensor | None = None  # model px per data px (x, y), see below

    monitor = "val/ade_px"  # what picks the best checkpoint: the paper's first metric

    @property
    def trainable(self) -> bool:
        """A learned stream with an optimizer (a baseline row ignores the optimizer settings a
        profile gives the learned rows, e.g. ``profile=kitti``'s learning rate)."""
        return self.learned and self.hparams.box_optimizer is not None

    @property
    def learned(self) -> bool:
        """A learned box stream (a decoder), not a baseline forecasting from its own forward."""
        return hasattr(self.box, "decoder")

    @property
    def stochastic(self) -> bool:
        """Whether the K modes differ (sampled draws, dropout masks, or sampled ego priors)."""
        ego = self.ego is not None and (self.ego_aleatoric or self.ego_epistemic)
        return self.learned and (ego or self.box_aleatoric or self.box_epistemic)

    @property
    def uncertain(self) -> bool:
        """Whether the forecast has a predictive distribution (to score and calibrate)."""
        return self.stochastic or self.box_aleatoric

    def fit_baseline(self, train: Batch, val: Batch) -> None:
        """A fitted baseline (models/fitted.py) fits on train, chooses on val; else nothing."""
        if hasattr(self.box, "fit"):
            self.box.fit(train, val)

    def fit_normalisation(self, train: Batch) -> None:
        """Normalisation statistics of the training split (the ego net's come from its stage:
        load it first, the box net reads them)."""
        if hasattr(self.box, "fit_normalisation"):
            ego_norm = None if self.ego is None else self.ego.norm
            self.box.fit_normalisation(train.box_past, train.box_future, train.flow_past, ego_norm)

    def use_image_size(self, image_size: tuple[int, int]) -> None:
        """Forecast boxes of images of ``image_size`` with a model trained on another size:
        inputs are rescaled to the training geometry, forecasts back (eval, predict)."""
        scale = getattr(self.box, "image_scale", None)
        if scale is None:
            return
        width, height = image_size
        ratio = torch.stack([scale[0] / width, scale[1] / height])
        self.data_scale = None if torch.all(ratio == 1) else ratio

    def forecast(
        self, batch: Batch, modes: int | None = None, deterministic: bool = False
    ) -> Forecast:
        """K (or ``modes``) modes of boxes (B, K, T, 4): centre x, centre y, width, height px.
        ``deterministic``: one mode, each stream's mean fed back (with MC dropout off, the
        mean forecast an export holds)."""
        if self.data_scale is None:
            return self._forecast(batch, modes, deterministic)
        boxes = self.data_scale.repeat(2)
        flow = None if batch.flow_past is None else batch.flow_past * self.data_scale.repeat(25)
        inner = Batch(ego_past=batch.ego_past, box_past=batch.box_past * boxes, flow_past=flow)
        return self._forecast(inner, modes, deterministic).scaled(1 / boxes)

    def _forecast(self, batch: Batch, modes: int | None, deterministic: bool) -> Forecast:
        """``forecast`` in the image geometry the model was trained in."""
        if not self.learned:
            return self.box(batch.box_past)
        stochastic = self.stochastic and not deterministic
        modes = (modes or self.k) if stochastic else 1
        return forecast_boxes(
            self.box,
            self.ego,
            batch.box_past,
            batch.flow_past,
            batch.ego_past,
            modes,
            sample=not deterministic,
            stochastic=stochastic,
        )

    def _teacher_prob(self, validating: bool) -> float | None:
        if self.teacher_schedule is None:
            return None
        if validating:
            return self.teacher_schedule[1]
        epochs = self.trainer.max_epochs if self._trainer is not None else 1
        return teacher_probability(self.teacher_schedule, self.current_epoch, epochs)

    def _loss(self, batch: Batch, validating: bool) -> torch.Tensor:
        """Joint loss: each stream decoded as in training (``_teacher_prob``); the box decoder
        conditioned on the ego stream's draws of the same rollout (aleatoric ego, while
        training) or on its means."""
        prob = self._teacher_prob(validating)
        prior, ego_loss = None, None
        if self.ego is not None:
            past, future = batch.ego_past, batch.ego_future
            noisy = self.ego_aleatoric and not validating
            if prob is None or not self.ego_aleatoric:
                ego_out = loss_out = self.ego(past, sample=noisy)
                if noisy and self.ego.decoder.sampler == "per_step":
                    # Its draws are fed back, so that rollout is not the one the ego stage
                    # trained on (the mean fed back): the ego loss stays on the mean rollout.
                    loss_out = self.ego(past)
            else:
                teacher = self.ego.norm(future)
                ego_out = loss_out = self.ego(past, sample=True, teacher=teacher, teacher_prob=prob)
            ego_loss, prior = self.ego.loss(loss_out, future), ego_out.values
        box_past, box_future = batch.box_past, batch.box_future
        if prob is None or not self.box_aleatoric:
            box_out = self.box(box_past, batch.flow_past, prior)
        else:
            teacher = self.box.targets(box_past, box_future)
            box_out = self.box(
                box_past, batch.flow_past, prior, sample=True, teacher=teacher, teacher_prob=prob
            )
        box_loss = self.box.loss(box_out, box_past, box_future)
        loss = self.box_weight * box_loss
        if ego_loss is not None:
            loss = loss + self.ego_weight * ego_loss
        self._stream_losses = {"box": box_loss.detach(), "ego": ego_loss}
        return loss

    def training_step(self, batch: Batch, batch_idx: int) -> torch.Tensor:
        loss = self._loss(batch, validating=False)
        check_finite(loss, "joint loss", self.current_epoch, self.global_step)
        streams = {f"train/loss_{name}": v for name, v in self._stream_losses.items()}
        losses = {"train/loss": loss, **streams}
        log_training_step(self, losses, len(batch))
        return loss

    def _update(self, metric: BestOfK, batch: Batch, forecast: Forecast) -> None:
        target = xyxy_to_cxcywh(batch.box_future)
        scores = forecast.mode_scores(BOX_MIN_VARIANCE_PX2)
        centres = forecast.values[..., :2]
        metric.update(
            centres, target[..., :2], forecast.values, target, scores=scores, group=batch.video
        )

    def validation_step(self, batch: Batch, batch_idx: int) -> None:
        self.log(
            "val/loss",
            self._loss(batch, validating=True),
            prog_bar=True,
            batch_size=len(batch),
            sync_dist=True,
        )
        self._update(self.val_error, batch, self.forecast(batch))

    def on_validation_epoch_end(self) -> None:
        errors = self.val_error.compute()
        self.log("val/ade_px", errors["ade"], prog_bar=True)
        self.log("val/fde_px", errors["fde"])
        self.log("val/fiou", errors["fiou"])
        self.val_error.reset()

    def test_step(self, batch: Batch, batch_idx: int) -> None:
        forecast = self.forecast(batch)
        self._update(self.test_error, batch, forecast)
        target = xyxy_to_cxcywh(batch.box_future)
        centre = forecast.predictive(0)
        if centre is not None:
            mean, cov = centre
            self.test_centre.update(mean, cov, target[..., :2], self.temperature[0])
            mean, cov = forecast.predictive(1)
            self.test_size.update(mean, cov, target[..., 2:], self.temperature[1])
        if self.stochastic:
            curve = self.forecast(batch, CURVE_MAX_K).values[..., :2]
            self.test_curve.update(curve, target[..., :2])

    def on_test_epoch_end(self) -> None:
        """The test metrics reach the loggers too (CSV, TensorBoard, ...)."""
        results = self.test_results()
        values = {f"test/{k}": v for k, v in results.items() if isinstance(v, float)}
        self.log_dict(values)

    def test_results(self) -> dict[str, float | None]:
        """Best-of-K ``ade_px, fde_px, fiou``; the model's own top mode's ``*_top1``; the
        independent ``min_fde_px, max_fiou``; ``nll, coverage_1sigma, coverage_2sigma``
        (NLL of the centre plus that of the size, coverage of the centre) and ``temperature``."""
        errors = self.test_error.compute()
        out: dict[str, Any] = {
            "ade_px": float(errors["ade"]),
            "fde_px": float(errors["fde"]),
            "fiou": float(errors["fiou"]),
            "ade_px_top1": float(errors["ade_top1"]),
            "fde_px_top1": float(errors["fde_top1"]),
            "fiou_top1": float(errors["fiou_top1"]),
            "min_fde_px": float(errors["min_fde"]),
            "max_fiou": float(errors["max_fiou"]),
            "nll": None,
            "coverage_1sigma": None,
            "coverage_2sigma": None,
            "temperature": None,
        }
        if self.test_centre.update_called:
            centre, size = self.test_centre.compute(), self.test_size.compute()
            out["nll"] = float(centre["nll"] + size["nll"])
            out["coverage_1sigma"] = float(centre["coverage_1sigma"])
            out["coverage_2sigma"] = float(centre["coverage_2sigma"])
            out["temperature"] = {
                pair: temperature_results(t)
                for pair, t in zip(("centre", "size"), self.temperature, strict=True)
            }
        return out

    @torch.no_grad()
    def calibrate(self, loader: Any) -> None:
        """Fit the centre and size temperatures on ``loader`` (the validation split); no-op
        for rows without uncertainty."""
        if not self.uncertain:
            return
        self.eval()
        parts = []
        for batch in loader:
            forecast = self.forecast(batch)
            target = xyxy_to_cxcywh(batch.box_future)
            parts.append((*forecast.predictive(0), *forecast.predictive(1), target))
        centre_mean, centre_cov, size_mean, size_cov, target = (
            torch.cat(p) for p in zip(*parts, strict=True)
        )
        floor = BOX_MIN_VARIANCE_PX2
        self.temperature[0] = torch.tensor(
            fit_calibration(centre_mean, centre_cov, target[..., :2], floor)
        )
        self.temperature[1] = torch.tensor(
            fit_calibration(size_mean, size_cov, target[..., 2:], floor)
        )

    def set_videos(self, names: list[str]) -> None:
        """Break the test metrics down by video (``metrics.json``: ``per_video``)."""
        self.video_names = list(names)
        self.test_error = BestOfK(with_iou=True, groups=len(names))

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
        """minADE / minFDE (px) for K = 1 .. 20, or None for deterministic rows."""
        return curve_results(self.test_curve, 3)

    def configure_optimizers(self):
        hp = self.hparams
        groups = [("box", self.box, hp.box_optimizer, hp.box_lr_schedule)]
        if self.ego is not None:
            groups.append(("ego", self.ego, hp.ego_optimizer, hp.ego_lr_schedule))
        return optimisers(groups)
