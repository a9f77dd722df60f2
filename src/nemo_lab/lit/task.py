"""``ForecastTask``: what the ego task (Table I) and the box task (Table II) share, once.

A task forecasts K modes of a batch (``forecast``) and says what its metrics score of them
(``scored``: the paths, targets, the model's ranking, the predictive pairs); everything else
is here: the Lightning hooks (train, validate, test, optimisers), fitting the normalisation
and the baselines on the training split in ``setup`` (before anything trains or forecasts),
the metrics of the registry (``metrics.registry``) overall and per test video, the
validation-fitted temperatures and the minADE / minFDE curve against K.

The words, one meaning each: ``learned`` (the stream is a network), ``trains`` (it has an
optimiser in this run), ``modes_differ`` (its K modes are not all one forecast: draws,
dropout masks, sampled ego priors), ``scores_anything`` (its forecasts have metrics). Every
row that scores has a predictive distribution: its own, or the Gaussian of its errors.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import lightning as L
import torch
from torch import nn

from nemo_lab.data.batch import Batch
from nemo_lab.lit.common import (
    check_finite,
    curve_results,
    log_training_step,
    optimisers,
    teacher_probability,
)
from nemo_lab.metrics import MinErrorCurve
from nemo_lab.metrics.classes import Scored
from nemo_lab.metrics.functional import fit_temperature
from nemo_lab.metrics.registry import STREAMS, MetricContext, MetricSet, metrics_of
from nemo_lab.models.forecast import Forecast
from nemo_lab.models.residuals import ResidualGaussian

CURVE_MAX_K = 20  # minADE / minFDE are also reported for K = 1 .. 20 (rows whose modes differ)


def stream_monitor(stream: str) -> str:
    """What picks a stream's best checkpoint: the validation ADE of the model's own most likely
    forecast (top-1; the oracle best-of-K rewards spread, not a forecast worth having)."""
    return f"val/{metrics_of(stream, table='top1')[0].name(stream)}"


def validation_metrics(stream: str) -> list:
    """What a validation pass logs: the top-1 and the paper's metrics (``val/<key>``)."""
    return metrics_of(stream, table="top1") + metrics_of(stream, paper=True)


class ForecastTask(L.LightningModule):
    """The shared task; a subclass sets ``stream`` and writes the abstract methods."""

    stream = ""  # "ego" | "box": the block of metrics.json and of the metric registry
    loss_name = "loss"  # how a diverged loss is named
    PAIR_NAMES: tuple[str, ...] = ()  # the Gaussian pairs, as metrics.json names them

    def __init__(self, k: int, teacher_schedule: list[float] | None, steps: int):
        super().__init__()
        self.k = k
        self._masks: int | None = None
        self._draws = True
        self.predictive_first = False
        self.teacher_schedule = teacher_schedule
        spec = STREAMS[self.stream]
        self.min_variance = spec.min_variance
        # Per Gaussian pair, the one validation-fitted scale of its standard deviations.
        self.register_buffer("temperature", torch.ones(spec.pairs))
        self.residuals = ResidualGaussian(steps, spec.pairs, drawn=1)
        self.dt = 0.1  # seconds a step (the data's, from ``prepare``)
        self.val_metrics = MetricSet(self.stream, only=("best_of_k",))
        self.test_metrics = MetricSet(self.stream)
        self.test_curve = MinErrorCurve(CURVE_MAX_K)
        self.video_names: list[str] = []
        self.prepared = False  # normalisation and baselines fitted (or loaded with the weights)

    # ---- what a task says about itself -------------------------------------------------------

    @property
    def monitor(self) -> str:
        """What picks the best checkpoint (``stream_monitor``)."""
        return stream_monitor(self.stream)

    @property
    def masks(self) -> int | None:
        """How many MC-dropout masks an agent's K modes share at test (None: one per mode;
        ``models.layers.ModeDropout``): the task's, applied to every net it holds."""
        return self._masks

    @masks.setter
    def masks(self, value: int | None) -> None:
        if value is not None and value < 1:
            raise ValueError(f"masks must be >= 1 or None, got {value}")
        self._masks = value
        for net in self.nets().values():
            dropout = getattr(getattr(net, "decoder", None), "dropout", None)
            if dropout is not None:
                dropout.masks = value

    @property
    def draws(self) -> bool:
        """Whether a Gaussian row draws its modes at test (False: each mode is its mean path,
        so the modes differ by their dropout masks or mixture components only)."""
        return self._draws

    @draws.setter
    def draws(self, value: bool) -> None:
        if not value and not self.differs_without_draws:
            raise ValueError(
                "draws=false leaves modes that differ by dropout masks or mixture components "
                "only, and this row (or its ego stream) has neither (its K modes would be one "
                "forecast)"
            )
        self._draws = value

    def use_mode_settings(self, masks: int | None, draws: bool, predictive_first: bool) -> None:
        """How its K modes are made at test (``sampler.masks``, ``draws``, ``predictive_first``);
        set once its nets are built."""
        self.masks, self.draws, self.predictive_first = masks, draws, predictive_first

    def first_guess(self, forecast: Forecast) -> Forecast:
        """``forecast`` with mode 0's guess Eq. 4's mean of its first K modes (weighted by their
        probabilities where given) when ``predictive_first`` and its modes differ: the point
        forecast of the whole distribution, not one mask's or one ego draw's path. Its modes
        that share ``masks`` dropout masks are counted as that many (``distinct_modes``)."""
        if self.masks is not None:
            forecast = replace(forecast, distinct_modes=self.masks)
        if not self.predictive_first or not forecast.modes_differ or forecast.values.shape[1] < 2:
            return forecast
        modes = forecast.first(self.k)
        weights = modes.probabilities
        if weights is None:
            mean = modes.means.mean(1)
        else:
            mean = (weights[:, :, None, None] * modes.means).sum(1)
        values = torch.cat([mean[:, None], forecast.values[:, 1:]], 1)
        return replace(forecast, values=values)

    @property
    def differs_without_draws(self) -> bool:
        """Whether its modes differ with no Gaussian draw (MC dropout, a mixture head), every
        stream that draws included."""
        raise NotImplementedError

    def nets(self) -> dict[str, nn.Module]:
        raise NotImplementedError

    @property
    def learned(self) -> bool:
        raise NotImplementedError

    @property
    def trains(self) -> bool:
        raise NotImplementedError

    @property
    def modes_differ(self) -> bool:
        raise NotImplementedError

    @property
    def scores_anything(self) -> bool:
        """Whether its forecasts have metrics at all (ORB odometry has no metric scale)."""
        return True

    def fit_data(self, train: Batch, val: Batch) -> None:
        """Fit what comes from the data (normalisation, a baseline's closed form)."""
        raise NotImplementedError

    def forecast(self, batch: Batch, modes: int | None = None) -> Forecast:
        raise NotImplementedError

    def scored(self, batch: Batch, forecast: Forecast, rank: bool = True) -> Scored | None:
        """What the metrics score of ``forecast`` (None: nothing, e.g. unscaled odometry);
        ``rank``: with the model's ranking of its modes."""
        raise NotImplementedError

    def forecast_target(self, batch: Batch) -> torch.Tensor:
        """The truth (B, T, D) in the units a forecast's values have (ego: speed, yaw rate;
        boxes: centre x, y, width, height px)."""
        raise NotImplementedError

    def decode_loss(self, batch: Batch, validating: bool) -> tuple[torch.Tensor, dict]:
        """The training loss and its parts (``train/<part>`` in the logs; None: not this row)."""
        raise NotImplementedError

    def optimiser_groups(self) -> list[tuple[str, nn.Module, Any, Any]]:
        raise NotImplementedError

    def prior_alternatives(self, batch: Batch) -> dict[str, Forecast]:
        """The batch forecast with other priors, by name (none unless a stream has a prior)."""
        return {}

    # ---- data ------------------------------------------------------------------------------

    def setup(self, stage: str) -> None:
        datamodule = self.trainer.datamodule
        if datamodule is not None:
            self.prepare(datamodule)

    def prepare(self, datamodule: Any) -> None:
        """Fit normalisation and baselines on ``datamodule``'s training split (once: a task
        loaded with its weights has them) and break the test metrics down by its videos."""
        if not self.prepared:
            self.fit_data(datamodule.sets["train"].windows, datamodule.sets["val"].windows)
            self.prepared = True
        names = [rec.video_id for rec in datamodule.data.recordings]
        if names != self.video_names or self.dt != datamodule.data.dt:
            self.video_names, self.dt = names, float(datamodule.data.dt)
            context = MetricContext(self.dt, self.residuals.chol.shape[0])
            self.test_metrics = MetricSet(self.stream, groups=len(names), context=context)

    # ---- training ----------------------------------------------------------------------------

    def teacher_prob(self, validating: bool = False) -> float | None:
        """This epoch's probability of feeding the truth (None: free-running on the mean)."""
        return self.scheduled(self.teacher_schedule, validating)

    def scheduled(self, schedule: list[float] | None, validating: bool = False) -> float | None:
        """This epoch's value of a ``[start, end]`` schedule, linear over the epochs (its end
        when validating; None without a schedule)."""
        if schedule is None:
            return None
        if validating:
            return schedule[1]
        epochs = self.trainer.max_epochs if self._trainer is not None else 1
        return teacher_probability(schedule, self.current_epoch, epochs)

    def training_step(self, batch: Batch, batch_idx: int) -> torch.Tensor:
        loss, parts = self.decode_loss(batch, validating=False)
        check_finite(loss, self.loss_name, self.current_epoch, self.global_step)
        losses = {"train/loss": loss, **{f"train/{k}": v for k, v in parts.items()}}
        log_training_step(self, losses, len(batch))
        return loss

    def configure_optimizers(self):
        return optimisers(self.optimiser_groups())

    # ---- validation and test -----------------------------------------------------------------

    def validation_step(self, batch: Batch, batch_idx: int) -> None:
        loss, _ = self.decode_loss(batch, validating=True)
        self.log("val/loss", loss, prog_bar=True, batch_size=len(batch), sync_dist=True)
        scored = self.scored(batch, self.forecast(batch))
        if scored is not None:
            self.val_metrics.update(scored)

    def on_validation_epoch_end(self) -> None:
        values = self.val_metrics.tensors()
        for i, metric in enumerate(validation_metrics(self.stream)):
            key = metric.name(self.stream)
            if key in values:  # the float64 value: the kept checkpoint's score as computed
                self.log(f"val/{key}", values[key], prog_bar=i == 0)
        self.val_metrics.reset()

    def distribution(self, forecast: Forecast) -> Forecast:
        """``forecast`` with a predictive distribution: a row with none of its own (a point
        forecast) gets the Gaussian of its errors on the training split (``ResidualGaussian``)."""
        if forecast.covs is not None or forecast.modes_differ or not self.residuals.fitted:
            return forecast
        covs = self.residuals.covs(forecast.means.shape[0], forecast.means.shape[1])
        return replace(forecast, covs=covs.to(forecast.means))

    def guesses(self, batch: Batch, forecast: Forecast, modes: int) -> Forecast:
        """``modes`` guesses of the batch: the row's own modes where they differ (``forecast``'s
        when it has that many), else draws of the Gaussian of its errors around its forecast
        (guess 0: the forecast itself)."""
        if self.modes_differ:
            return forecast if forecast.values.shape[1] >= modes else self.forecast(batch, modes)
        if not self.residuals.fitted:
            return forecast
        values = self.residuals.draws(forecast.means, modes, self.temperature)
        return Forecast(values, values, None, modes_differ=True)

    def test_step(self, batch: Batch, batch_idx: int) -> None:
        """One forecast of max(K, 20) modes (or guesses): its first K are scored, all of them
        make the min-error-vs-K curve, so the curve at K is the metric at K."""
        drawn = max(self.k, CURVE_MAX_K)
        own = self.forecast(batch, drawn) if self.modes_differ else self.forecast(batch)
        forecast = self.distribution(own.first(self.k))
        scored = self.scored(batch, forecast)
        if scored is None:
            return
        guesses = self.guesses(batch, own, drawn)
        equal_k = self.scored(batch, guesses.first(self.k), rank=False)
        priors = {k: self.scored(batch, f) for k, f in self.prior_alternatives(batch).items()}
        self.test_metrics.update(replace(scored, equal_k=equal_k, priors=priors or None))
        if self.modes_differ or self.residuals.fitted:
            curve = self.scored(batch, guesses.first(CURVE_MAX_K), rank=False)
            self.test_curve.update(curve.paths, curve.target)

    def on_test_epoch_end(self) -> None:
        """The test metrics reach the loggers too (CSV, TensorBoard, ...)."""
        values = {f"test/{k}": v for k, v in self.test_results().items() if isinstance(v, float)}
        if values:
            self.log_dict(values)

    def test_results(self) -> dict[str, Any]:
        """The stream's metrics (every key of the registry, None where undefined), the fitted
        ``temperature`` of each Gaussian pair and the distribution's ``reliability`` (coverage
        per level and step)."""
        out: dict[str, Any] = self.test_metrics.results()
        out["temperature"] = out["reliability"] = None
        if self.test_metrics.seen("calibration"):
            pairs = zip(self.PAIR_NAMES, self.temperature, strict=True)
            out["temperature"] = {name: round(float(t), 4) for name, t in pairs}
            out["reliability"] = self.test_metrics.groups["calibration"].reliability()
        return out

    def per_video(self) -> dict[str, dict[str, float]] | None:
        """Per test video: its windows and its per-video metrics."""
        return self.test_metrics.per_group(self.video_names) if self.video_names else None

    def test_curve_results(self) -> dict[str, list[float]] | None:
        """minADE / minFDE for K = 1 .. 20, or None for rows whose modes do not differ."""
        digits = STREAMS[self.stream].length_decimals + 1
        return curve_results(self.test_curve, digits)

    @torch.no_grad()
    def calibrate(self, datamodule: Any) -> None:
        """Fit the distribution on data the test never sees: a row without modes of its own
        gets the Gaussian of its errors on the training split; then each Gaussian pair's one
        temperature, the NLL-optimal scale of its standard deviations on the validation split
        (``fit_temperature``). Nothing for a forecast that scores nothing."""
        self.eval()
        if not self.scores_anything:
            return
        if not self.modes_differ:
            errors = [
                self.forecast_target(b) - self.forecast(b).means[:, 0]
                for b in datamodule.loader("train")
            ]
            self.residuals.fit(torch.cat(errors))
        parts = []
        for batch in datamodule.loader("val"):
            scored = self.scored(batch, self.distribution(self.forecast(batch)), rank=False)
            if scored is None or not scored.pairs:
                return
            parts.append([(p.mean, p.cov, p.target) for p in scored.pairs])
        for i, pair in enumerate(zip(*parts, strict=True)):
            mean, cov, target = (torch.cat(t) for t in zip(*pair, strict=True))
            self.temperature[i] = fit_temperature(mean, cov, target, self.min_variance)
