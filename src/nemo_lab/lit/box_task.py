"""Table II: future object localisation, optionally conditioned on the ego stream (joint)."""

from __future__ import annotations

import lightning as L
import torch

from nemo_lab.core.geometry import xyxy_to_cxcywh
from nemo_lab.lit.common import check_finite, curve_results, rmsprop_with_steps
from nemo_lab.lit.ego_task import CURVE_MAX_K
from nemo_lab.metrics import BestOfK, GaussianCalibration, MinErrorCurve
from nemo_lab.models.ego import EgoMotionNet
from nemo_lab.models.fol import ConstVelBox, FOLNet
from nemo_lab.models.forecast import Forecast

# Variance floor of the predicted box distribution when scoring it: one square pixel, the
# resolution of the labels, so a collapsed covariance cannot make the NLL unbounded.
BOX_MIN_VARIANCE_PX2 = 1.0


class BoxTask(L.LightningModule):
    """Trains ``FOLNet`` jointly with a (pre-trained) ``EgoMotionNet``:
    loss = ego_weight * ego loss + box_weight * box loss (paper: 0.2 and 1.0), each stream with
    its own learning-rate schedule. Ego mode k conditions box mode k at test."""

    def __init__(
        self,
        box: FOLNet | ConstVelBox,
        ego: EgoMotionNet | None = None,
        *,
        k: int,
        box_aleatoric: bool,
        box_epistemic: bool,
        ego_aleatoric: bool = False,
        ego_epistemic: bool = False,
        box_lr: float = 1e-3,
        box_lr_step_epochs: int = 20,
        box_lr_gamma: float = 0.2,
        ego_lr: float = 1e-3,
        ego_lr_step_epochs: int = 20,
        ego_lr_gamma: float = 0.5,
        ego_weight: float = 0.2,
        box_weight: float = 1.0,
        box_teacher_forcing: bool = False,
        ego_teacher_forcing: bool = False,
    ):
        super().__init__()
        self.box, self.ego = box, ego
        self.k = k
        self.box_aleatoric, self.box_epistemic = box_aleatoric, box_epistemic
        self.ego_aleatoric, self.ego_epistemic = ego_aleatoric, ego_epistemic
        self.lrs = {
            "box": (box_lr, box_lr_step_epochs, box_lr_gamma),
            "ego": (ego_lr, ego_lr_step_epochs, ego_lr_gamma),
        }
        self.ego_weight, self.box_weight = ego_weight, box_weight
        self.box_teacher_forcing = box_teacher_forcing and getattr(box, "gaussian", False)
        self.ego_teacher_forcing = ego_teacher_forcing and ego is not None and ego.gaussian
        self.val_error = BestOfK(with_iou=True)
        self.test_error = BestOfK(with_iou=True)
        self.test_centre = GaussianCalibration(min_variance=BOX_MIN_VARIANCE_PX2)
        self.test_size = GaussianCalibration(min_variance=BOX_MIN_VARIANCE_PX2)
        self.test_curve = MinErrorCurve(CURVE_MAX_K)

    monitor = "val/ade_px"  # what picks the best checkpoint: the paper's first metric

    @property
    def stochastic(self) -> bool:
        ego = self.ego is not None and (self.ego_aleatoric or self.ego_epistemic)
        return ego or self.box_aleatoric or self.box_epistemic

    def forecast(self, batch: dict[str, torch.Tensor], modes: int | None = None) -> Forecast:
        """K (or ``modes``) modes of boxes (B, K, T, 4): centre x, centre y, width, height px."""
        if isinstance(self.box, ConstVelBox):
            return self.box(batch["box_past"])
        modes = (modes or self.k) if self.stochastic else 1
        prior = None
        if self.ego is not None:
            prior = self.ego(batch["ego_past"], modes, sample=self.ego_aleatoric).values
        out = self.box(
            batch["box_past"], batch.get("flow_past"), prior, modes, sample=self.box_aleatoric
        )
        return self.box.forecast(out, batch["box_past"], self.stochastic)

    def _loss(self, batch: dict[str, torch.Tensor], noisy_prior: bool) -> torch.Tensor:
        """Joint loss, decoding free-running (Gaussian heads optionally teacher-forced); with
        ``noisy_prior`` the box decoder is conditioned on a sampled ego future (aleatoric ego)."""
        prior, ego_loss = None, None
        if self.ego is not None:
            past, future = batch["ego_past"], batch["ego_future"]
            if self.ego_teacher_forcing:
                ego_loss = self.ego.loss(self.ego(past, teacher=self.ego.norm(future)), future)
                prior = self.ego(past, sample=noisy_prior and self.ego_aleatoric).values
            else:
                ego_out = self.ego(past, sample=noisy_prior and self.ego_aleatoric)
                ego_loss, prior = self.ego.loss(ego_out, future), ego_out.values
        box_past, box_future = batch["box_past"], batch["box_future"]
        teacher = self.box.targets(box_past, box_future) if self.box_teacher_forcing else None
        box_out = self.box(box_past, batch.get("flow_past"), prior, teacher=teacher)
        loss = self.box_weight * self.box.loss(box_out, box_past, box_future)
        if ego_loss is not None:
            loss = loss + self.ego_weight * ego_loss
        return loss

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        loss = self._loss(batch, noisy_prior=True)
        check_finite(loss, "joint loss", self.current_epoch, self.global_step)
        self.log("train/loss", loss, prog_bar=True, batch_size=batch["box_past"].shape[0])
        return loss

    def _update(self, metric: BestOfK, batch: dict[str, torch.Tensor], forecast: Forecast) -> None:
        target = xyxy_to_cxcywh(batch["box_future"])
        metric.update(forecast.values[..., :2], target[..., :2], forecast.values, target)

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        self.log(
            "val/loss",
            self._loss(batch, noisy_prior=False),
            prog_bar=True,
            batch_size=batch["box_past"].shape[0],
            sync_dist=True,
        )
        self._update(self.val_error, batch, self.forecast(batch))

    def on_validation_epoch_end(self) -> None:
        errors = self.val_error.compute()
        self.log("val/ade_px", errors["ade"], prog_bar=True)
        self.log("val/fde_px", errors["fde"])
        self.log("val/fiou", errors["fiou"])
        self.val_error.reset()

    def test_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        forecast = self.forecast(batch)
        self._update(self.test_error, batch, forecast)
        target = xyxy_to_cxcywh(batch["box_future"])
        centre = forecast.predictive(0)
        if centre is not None:
            self.test_centre.update(*centre, target[..., :2])
            size = forecast.predictive(1)
            self.test_size.update(*size, target[..., 2:])
        if self.stochastic:
            curve = self.forecast(batch, CURVE_MAX_K).values[..., :2]
            self.test_curve.update(curve, target[..., :2])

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
        groups = [(self.box, *self.lrs["box"])]
        if self.ego is not None:
            groups.append((self.ego, *self.lrs["ego"]))
        return rmsprop_with_steps(groups)
