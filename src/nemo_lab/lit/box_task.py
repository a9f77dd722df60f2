"""Table II: future object localisation, optionally conditioned on the ego stream (joint)."""

from __future__ import annotations

from typing import Any

import lightning as L
import torch

from nemo_lab.core.geometry import xyxy_to_cxcywh
from nemo_lab.core.instantiate import build
from nemo_lab.data.batch import Batch
from nemo_lab.lit.common import check_finite, curve_results, optimisers
from nemo_lab.lit.ego_task import CURVE_MAX_K
from nemo_lab.metrics import BestOfK, GaussianCalibration, MinErrorCurve
from nemo_lab.models.baselines import ConstVelBox
from nemo_lab.models.forecast import Forecast
from nemo_lab.models.nemo import forecast_boxes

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
    from the ego stage or a checkpoint.
    """

    def __init__(
        self,
        box_net: dict[str, Any],
        ego_net: dict[str, Any] | None = None,
        *,
        k: int,
        box_optimizer: dict[str, Any] | None = None,
        box_lr_schedule: dict[str, Any] | None = None,
        ego_optimizer: dict[str, Any] | None = None,
        ego_lr_schedule: dict[str, Any] | None = None,
        ego_weight: float = 0.2,
        box_weight: float = 1.0,
        box_teacher_forcing: bool = False,
        ego_teacher_forcing: bool = False,
        meta: dict[str, Any] | None = None,
    ):
        super().__init__()
        self.save_hyperparameters()
        self.box = build(box_net, "box.net")
        self.ego = None
        if ego_net is not None:
            with torch.random.fork_rng(devices=[]):  # its weights come from the ego stage
                self.ego = build(ego_net, "ego.net")
        self.k = k
        self.box_aleatoric = bool(getattr(self.box, "gaussian", False))
        self.box_epistemic = bool(getattr(self.box, "mc_dropout", False))
        self.ego_aleatoric = self.ego is not None and self.ego.gaussian
        self.ego_epistemic = self.ego is not None and self.ego.mc_dropout
        self.ego_weight, self.box_weight = ego_weight, box_weight
        self.box_teacher_forcing = box_teacher_forcing and self.box_aleatoric
        self.ego_teacher_forcing = ego_teacher_forcing and self.ego_aleatoric
        self.val_error = BestOfK(with_iou=True)
        self.test_error = BestOfK(with_iou=True)
        self.test_centre = GaussianCalibration(min_variance=BOX_MIN_VARIANCE_PX2)
        self.test_size = GaussianCalibration(min_variance=BOX_MIN_VARIANCE_PX2)
        self.test_curve = MinErrorCurve(CURVE_MAX_K)
        self.data_scale: torch.Tensor | None = None  # model px per data px (x, y), see below

    monitor = "val/ade_px"  # what picks the best checkpoint: the paper's first metric

    @property
    def trainable(self) -> bool:
        return self.hparams.box_optimizer is not None

    @property
    def stochastic(self) -> bool:
        ego = self.ego is not None and (self.ego_aleatoric or self.ego_epistemic)
        return ego or self.box_aleatoric or self.box_epistemic

    def fit_normalisation(self, train: Batch) -> None:
        """Normalisation statistics of the training split (the ego net's come from its stage)."""
        if hasattr(self.box, "fit_normalisation"):
            self.box.fit_normalisation(train.box_past, train.box_future, train.flow_past)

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
        if isinstance(self.box, ConstVelBox):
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

    def _loss(self, batch: Batch, noisy_prior: bool) -> torch.Tensor:
        """Joint loss, decoding free-running (Gaussian heads optionally teacher-forced); with
        ``noisy_prior`` the box decoder is conditioned on a sampled ego future (aleatoric ego)."""
        prior, ego_loss = None, None
        if self.ego is not None:
            past, future = batch.ego_past, batch.ego_future
            if self.ego_teacher_forcing:
                ego_loss = self.ego.loss(self.ego(past, teacher=self.ego.norm(future)), future)
                prior = self.ego(past, sample=noisy_prior and self.ego_aleatoric).values
            else:
                ego_out = self.ego(past, sample=noisy_prior and self.ego_aleatoric)
                ego_loss, prior = self.ego.loss(ego_out, future), ego_out.values
        box_past, box_future = batch.box_past, batch.box_future
        teacher = self.box.targets(box_past, box_future) if self.box_teacher_forcing else None
        box_out = self.box(box_past, batch.flow_past, prior, teacher=teacher)
        box_loss = self.box.loss(box_out, box_past, box_future)
        loss = self.box_weight * box_loss
        if ego_loss is not None:
            loss = loss + self.ego_weight * ego_loss
        self._stream_losses = {"box": box_loss.detach(), "ego": ego_loss}
        return loss

    def training_step(self, batch: Batch, batch_idx: int) -> torch.Tensor:
        loss = self._loss(batch, noisy_prior=True)
        check_finite(loss, "joint loss", self.current_epoch, self.global_step)
        size = len(batch)
        self.log("train/loss", loss, prog_bar=True, batch_size=size)
        self.log("train/loss_box", self._stream_losses["box"], batch_size=size)
        if self._stream_losses["ego"] is not None:
            self.log("train/loss_ego", self._stream_losses["ego"].detach(), batch_size=size)
        return loss

    def _update(self, metric: BestOfK, batch: Batch, forecast: Forecast) -> None:
        target = xyxy_to_cxcywh(batch.box_future)
        metric.update(forecast.values[..., :2], target[..., :2], forecast.values, target)

    def validation_step(self, batch: Batch, batch_idx: int) -> None:
        self.log(
            "val/loss",
            self._loss(batch, noisy_prior=False),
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
            self.test_centre.update(*centre, target[..., :2])
            size = forecast.predictive(1)
            self.test_size.update(*size, target[..., 2:])
        if self.stochastic:
            curve = self.forecast(batch, CURVE_MAX_K).values[..., :2]
            self.test_curve.update(curve, target[..., :2])

    def on_test_epoch_end(self) -> None:
        """The test metrics reach the loggers too (CSV, TensorBoard, ...)."""
        values = {f"test/{k}": v for k, v in self.test_results().items() if v is not None}
        self.log_dict(values)

    def test_results(self) -> dict[str, float | None]:
        """``ade_px, fde_px, fiou, nll, coverage_1sigma, coverage_2sigma``.

        NLL is that of the centre plus that of the size (px); coverage is of the box centre.
        """
        errors = self.test_error.compute()
        out: dict[str, float | None] = {
            "ade_px": float(errors["ade"]),
            "fde_px": float(errors["fde"]),
            "fiou": float(errors["fiou"]),
            "nll": None,
            "coverage_1sigma": None,
            "coverage_2sigma": None,
        }
        if self.test_centre.update_called:
            centre, size = self.test_centre.compute(), self.test_size.compute()
            out["nll"] = float(centre["nll"] + size["nll"])
            out["coverage_1sigma"] = float(centre["coverage_1sigma"])
            out["coverage_2sigma"] = float(centre["coverage_2sigma"])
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
