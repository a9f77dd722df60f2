"""Table II: future object localisation, optionally conditioned on the ego stream (joint)."""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Literal, get_args

import torch

from nemo_lab.core.geometry import xyxy_to_cxcywh
from nemo_lab.data.batch import Batch
from nemo_lab.data.recording import FLOW_GRID
from nemo_lab.lit.common import own_training_settings
from nemo_lab.lit.task import ForecastTask
from nemo_lab.lit.training_prior import TrainingPriors
from nemo_lab.metrics.classes import Pair, Scored
from nemo_lab.models.forecast import Forecast
from nemo_lab.models.nemo import PriorSource, fixed_prior, forecast_boxes
from nemo_lab.models.registry import (
    Fraction,
    LossWeight,
    Modes,
    OwnLossWeight,
    net_from_config,
)

OwnPrior = Literal["draw", "mean"]  # what of the ego stream's forecast trains the box stream
FittedPrior = Literal["mean", "draws"]  # what of a fitted ego forecast conditions the modes


class BoxTask(TrainingPriors, ForecastTask):
    """Trains the box stream jointly with a (pre-trained) ego stream:
    loss = ego_weight * ego loss + box_weight * box loss (paper: 0.2 and 1.0), each stream with
    its own learning-rate schedule. Ego mode k conditions box mode k at test.

    Built from plain configs like ``EgoTask`` (``box_net``, ``ego_net`` or None for rows
    without an ego prior, their optimizers and lr schedules), stored by
    ``save_hyperparameters``. Only the box net draws from the random stream when built (its
    initialisation depends on the seed set before this task is made); the ego net's weights come
    from the ego stage or a checkpoint. Both streams decode in training as in the ego stage:
    the mean fed back, or scheduled sampling (``teacher_schedule``) for Gaussian heads; the box
    decoder is conditioned on the ego stream's draws (the noisy prior) from that same rollout,
    or, with probability ``prior_schedule`` (linear from its first to its second value over the
    epochs), on the true future ego motion: the box stream first learns what the ego future
    says, then to read the ego stream's own. ``own_prior``: the ego stream's own prior in
    training is one draw of its forecast (``draw``) or its mean path (``mean``: what conditions
    top-1 at test, and what validation uses). ``detach_prior``: no gradient of the box loss
    reaches the ego stream through its prior (it trains on its own loss).
    ``prior_source`` (not stored: ``nemo-lab eval prior=...``) picks what conditions the box
    stream at test (``PriorSource``). A fitted ego stream (``ego=ridge``) does not train here:
    its mean path is the prior of every mode (the true future by ``prior_schedule``), or, with
    ``fitted_prior=draws``, mode k's is draw k of its residual Gaussian (draw 0 the mean path;
    training: one draw per scene), the noisy prior a learned Gaussian ego stream gives. A box
    net with ``prior_spread`` reads the ego forecast's spread beside it (zero for the truth).
    """

    stream = "box"
    loss_name = "joint loss"
    PAIR_NAMES = ("centre", "size")

    def __init__(
        self,
        box_net: dict[str, Any],
        ego_net: dict[str, Any] | None = None,
        *,
        k: Modes,
        masks: Modes | None = None,
        draws: bool = True,
        predictive_first: bool = False,
        box_optimizer: dict[str, Any] | None = None,
        box_lr_schedule: dict[str, Any] | None = None,
        ego_optimizer: dict[str, Any] | None = None,
        ego_lr_schedule: dict[str, Any] | None = None,
        ego_weight: LossWeight = 0.2,
        box_weight: OwnLossWeight = 1.0,
        teacher_schedule: list[Fraction] | None = None,
        prior_schedule: list[Fraction] | None = None,
        own_prior: OwnPrior = "draw",
        detach_prior: bool = True,
        fitted_prior: FittedPrior = "mean",
        meta: dict[str, Any] | None = None,
    ):
        for name, value, choices in (
            ("own_prior", own_prior, OwnPrior),
            ("fitted_prior", fitted_prior, FittedPrior),
        ):
            if value not in get_args(choices):
                raise ValueError(f"{name} must be one of {get_args(choices)}, got {value!r}")
        box = net_from_config(box_net, "box.net")
        box_optimizer, box_lr_schedule = own_training_settings(box, box_optimizer, box_lr_schedule)
        ego = None
        if ego_net is not None:
            with torch.random.fork_rng(devices=[]):  # its weights come from the ego stage
                ego = net_from_config(ego_net, "ego.net")
            ego_optimizer, ego_lr_schedule = own_training_settings(
                ego, ego_optimizer, ego_lr_schedule
            )
        super().__init__(k, teacher_schedule, box.t_pred)
        self.save_hyperparameters()
        self.box = box
        self.ego = ego
        self.box_aleatoric = bool(getattr(self.box, "gaussian", False))
        self.box_epistemic = bool(getattr(self.box, "mc_dropout", False))
        if ego is not None and ego.kind not in ("network", "fitted"):
            raise ValueError(
                f"ego_net {type(ego).__name__}: a {ego.kind} forecaster gives the box stream no "
                "prior of its own (expected a network or a fitted one)"
            )
        self.ego_fitted = ego is not None and ego.kind == "fitted"
        self.fitted_draws = self.ego_fitted and fitted_prior == "draws"
        self.ego_learned = ego is not None and ego.kind == "network"
        self.ego_aleatoric = self.ego_learned and ego.gaussian
        self.ego_epistemic = self.ego_learned and ego.mc_dropout
        self.ego_multimodal = self.ego_learned and ego.multimodal
        self.box_multimodal = bool(getattr(self.box, "multimodal", False))
        self.prior_spread = bool(getattr(box, "prior_spread", False))
        if self.prior_spread and not (self.ego_aleatoric and not self.ego_multimodal):
            raise ValueError(
                "box.net.prior_spread reads the ego forecast's spread: it needs a learned "
                "Gaussian ego stream with one head (ego.net.gaussian, components 1)"
            )
        if self.ego_multimodal and self.box_multimodal:
            raise ValueError(
                "box.net.components > 1 with ego.net.components > 1: box mode k is conditioned "
                "on ego mode k, and two mixtures' probabilities do not make one mode's; give "
                "one stream a mixture head"
            )
        self.ego_weight, self.box_weight = ego_weight, box_weight
        self.data_scale: torch.Tensor | None = None  # model px per data px (x, y), see below
        self.prior_schedule, self.detach_prior = prior_schedule, detach_prior
        self.own_prior = own_prior
        self.prior_source = PriorSource.model
        self.use_mode_settings(masks, draws, predictive_first)

    @property
    def learned(self) -> bool:
        """A learned box stream (a network), not a baseline forecasting from its own forward."""
        return self.box.kind == "network"

    @property
    def reads_flow(self) -> bool:
        """Whether the box net reads ROI-pooled flow (built with a flow encoder: a baseline
        never does, whatever ``box.flow`` says)."""
        return bool(getattr(self.box, "flow_dim", 0))

    @property
    def trains(self) -> bool:
        """A learned stream with an optimizer (a baseline row ignores the optimizer settings a
        profile gives the learned rows, e.g. ``profile=kitti``'s learning rate)."""
        return self.learned and self.hparams.box_optimizer is not None

    @property
    def modes_differ(self) -> bool:
        """Whether the K modes differ (sampled draws, dropout masks, a mixture's components,
        or ego priors that differ: sampled, drawn, or a mixture's components)."""
        ego = self.ego is not None and (
            self.ego_aleatoric or self.ego_epistemic or self.ego_multimodal or self.fitted_draws
        )
        return self.learned and (ego or self.box_differs)

    @property
    def box_differs(self) -> bool:
        """Whether the box stream's own modes differ (under one ego future for all)."""
        return self.box_aleatoric or self.box_epistemic or self.box_multimodal

    @property
    def differs_without_draws(self) -> bool:
        """Its modes differ by masks or components, and so do its ego stream's (eval and the
        ego stage score that stream as a task of its own, under the same setting)."""
        ego_masks = self.ego_epistemic or self.ego_multimodal
        own = self.box_epistemic or self.box_multimodal
        return self.learned and (ego_masks if self.ego_learned else own)

    def nets(self) -> dict[str, torch.nn.Module]:
        return {"box": self.box} if self.ego is None else {"box": self.box, "ego": self.ego}

    def fit_data(self, train: Batch, val: Batch) -> None:
        """Normalisation statistics of the training split (the ego net's come from its stage:
        load it first, the box net reads them); a fitted baseline fits on train, chooses on
        val."""
        if self.box.kind == "network":
            ego_norm = None if self.ego is None else self.ego.norm
            self.box.fit_normalisation(train.box_past, train.box_future, train.flow_past, ego_norm)
        elif self.box.kind == "fitted":
            self.box.fit(train, val)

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
        self,
        batch: Batch,
        modes: int | None = None,
        deterministic: bool = False,
        prior: PriorSource | None = None,
    ) -> Forecast:
        """K (or ``modes``) modes of boxes (B, K, T, 4): centre x, centre y, width, height px.
        ``deterministic``: one mode, each stream's mean fed back (with MC dropout off, the
        mean forecast an export holds). ``prior``: what conditions the box stream (default
        ``prior_source``; rows without an ego prior ignore it)."""
        prior = self.prior_source if prior is None else prior
        if self.data_scale is None:
            return self._forecast(batch, modes, deterministic, prior)
        boxes = self.data_scale.repeat(2)
        cells = FLOW_GRID * FLOW_GRID
        flow = None if batch.flow_past is None else batch.flow_past * self.data_scale.repeat(cells)
        inner = replace(batch, box_past=batch.box_past * boxes, flow_past=flow)
        return self._forecast(inner, modes, deterministic, prior).scaled(1 / boxes)

    def _forecast(
        self, batch: Batch, modes: int | None, deterministic: bool, source: PriorSource
    ) -> Forecast:
        """``forecast`` in the image geometry the model was trained in."""
        if not self.learned:
            return self.box(batch.box_past)
        fixed = self.ego is not None and source != PriorSource.model
        if fixed:  # one ego future for all modes: they differ by the box stream's own only
            modes_differ = self.box_differs and not deterministic
        else:
            modes_differ = self.modes_differ and not deterministic
        modes = (modes or self.k) if modes_differ else 1
        prior = None
        if fixed:
            past, future = batch.ego_past, batch.ego_future
            prior = fixed_prior(self.ego, source, past, future, self.prior_spread)
        forecast = forecast_boxes(
            self.box,
            self.ego,
            batch.box_past,
            batch.flow_past,
            batch.ego_past,
            modes,
            sample=not deterministic and self.draws,
            modes_differ=modes_differ,
            scene=batch.scene,
            prior=prior,
            fitted_draws=self.fitted_draws,
        )
        return self.first_guess(forecast)

    def forecast_target(self, batch: Batch) -> torch.Tensor:
        return xyxy_to_cxcywh(batch.box_future)

    def scored(self, batch: Batch, forecast: Forecast, rank: bool = True) -> Scored:
        """Centres (px) as the paths, whole boxes for the IoU, the centre and size pairs."""
        target = xyxy_to_cxcywh(batch.box_future)
        pairs = ()
        centre = forecast.predictive(0)
        if centre is not None:
            moments = (centre, forecast.predictive(1))
            pairs = tuple(
                Pair(
                    *moment,
                    target[..., 2 * i : 2 * i + 2],
                    float(self.temperature[i]),
                    forecast.means[..., 2 * i : 2 * i + 2],
                    None if forecast.covs is None else forecast.covs[..., i, :, :],
                )
                for i, moment in enumerate(moments)
            )
        return Scored(
            paths=forecast.values[..., :2],
            target=target[..., :2],
            scores=forecast.mode_scores(self.min_variance) if rank else None,
            boxes=forecast.values,
            target_boxes=target,
            pairs=pairs,
            group=batch.video,
            probabilities=forecast.probabilities,
            dt=self.dt,
            scene=batch.scene,
        )

    def decode_loss(self, batch: Batch, validating: bool) -> tuple[torch.Tensor, dict]:
        """Joint loss: each stream decoded as in training (``teacher_prob``); the box decoder
        conditioned on the ego stream's draws of the same rollout (aleatoric ego, while
        training) or on its means, per scene, or on the true future (``prior_schedule``)."""
        prob = self.teacher_prob(validating)
        prior, ego_loss = None, None
        if self.ego_fitted:
            prior = self._fitted_training_prior(batch, validating)
        elif self.ego is not None:
            prior, ego_loss = self._training_prior(batch, prob, validating)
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
        return loss, {"loss_box": box_loss.detach(), "loss_ego": ego_loss}

    def prior_alternatives(self, batch: Batch) -> dict[str, Forecast]:
        """The batch forecast with the true and with a constant ego future as the prior (rows
        with an ego prior): what the prior can give, and what no ego forecast gives."""
        if self.ego is None or not self.learned:
            return {}
        sources = (PriorSource.true, PriorSource.constant)
        return {f"{s}_ego": self.forecast(batch, prior=s) for s in sources}

    def optimiser_groups(self) -> list[tuple[str, torch.nn.Module, Any, Any]]:
        hp = self.hparams
        groups = [("box", self.box, hp.box_optimizer, hp.box_lr_schedule)]
        if self.ego_learned:
            groups.append(("ego", self.ego, hp.ego_optimizer, hp.ego_lr_schedule))
        return groups
