"""The two streams composed, as NEMO does: ego mode k conditions box mode k.

All agents of one scene (one video frame) share one ego past, so one ego forecast: its K
futures are decoded once per scene and every agent of that scene is conditioned on the same
K futures (the paper's picture, and K times fewer ego decodes than one per agent)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import StrEnum

import torch
from torch import nn

from nemo_lab.models.forecast import Forecast, StreamOutput


class PriorSource(StrEnum):
    """Which ego future conditions the box stream of a row with an ego prior."""

    model = "model"  # the ego stream's own K futures (NEMO)
    true = "true"  # the true future ego motion (an oracle: how much the prior can give)
    constant = "constant"  # the last observed ego motion held (what no ego forecast gives)


@dataclass(frozen=True)
class Scenes:
    """A batch's rows grouped by scene: ``first`` (S,) one row of each scene, ``of_row`` (B,)
    each row's scene. Without scene ids every row is its own scene."""

    first: torch.Tensor
    of_row: torch.Tensor

    @classmethod
    def of(cls, scene: torch.Tensor | None, rows: int, device: torch.device) -> Scenes:
        index = torch.arange(rows, device=device)
        if scene is None:
            return cls(index, index)
        _, of_row = torch.unique(scene, return_inverse=True)
        first = torch.full((int(of_row.max()) + 1 if rows else 0,), rows, device=device)
        first = first.scatter_reduce(0, of_row, index, "amin")
        return cls(first, of_row)

    def __len__(self) -> int:
        return int(self.first.shape[0])

    def spread(self, per_scene: torch.Tensor, modes: int) -> torch.Tensor:
        """(S * modes, ...) rows, ``modes`` per scene -> (B * modes, ...), each row its
        scene's."""
        grouped = per_scene.reshape(len(self), modes, *per_scene.shape[1:])
        return grouped[self.of_row].reshape(-1, *per_scene.shape[1:])

    def pasts(self, ego_past: torch.Tensor) -> torch.Tensor:
        """The one ego past of each scene (S, T, D); refused when a scene's rows differ (a
        wrong scene id would silently condition agents on another frame's ego)."""
        past = ego_past[self.first]
        if not torch.equal(past[self.of_row], ego_past):
            raise ValueError("rows of one scene have different ego pasts: wrong scene ids")
        return past


def with_spread(prior: torch.Tensor, out: StreamOutput | None) -> torch.Tensor:
    """``prior`` (..., T, D) with each step's standard deviation of the ego forecast ``out``
    appended (..., T, 2D), normalised units; zeros without one (a certain prior: the true
    future, a held motion). What a box stream with ``prior_spread`` reads."""
    if out is None:
        return torch.cat([prior, torch.zeros_like(prior)], -1)
    if out.dists is None or out.logits is not None:
        raise ValueError("a prior's spread needs a Gaussian ego head without mixture components")
    return torch.cat([prior, out.dists[0].sigma], -1)


def ego_prior(
    ego: nn.Module,
    ego_past: torch.Tensor,
    modes: int,
    sample: bool,
    scenes: Scenes | None,
    spread: bool = False,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """The ego stream's ``modes`` futures of each row (B * modes, T, D), normalised, decoded
    once per scene (None: once per row; aleatoric rows draw, when ``sample``), with their
    spread (``with_spread``) when ``spread``, and their probabilities (B, modes) where the ego
    stream gives them (a mixture head), else None."""
    sample = sample and ego.gaussian
    out = ego(ego_past if scenes is None else scenes.pasts(ego_past), modes, sample=sample)
    values = with_spread(out.values, out) if spread else out.values
    if scenes is None:
        return values, out.probabilities
    probabilities = out.probabilities
    if probabilities is not None:
        probabilities = scenes.spread(probabilities.reshape(-1), modes).reshape(-1, modes)
    return scenes.spread(values, modes), probabilities


def fixed_prior(
    ego: nn.Module,
    source: PriorSource,
    ego_past: torch.Tensor,
    ego_future: torch.Tensor | None,
    spread: bool = False,
) -> torch.Tensor:
    """One ego future per row (B, T, D), normalised, that conditions every mode of the row: a
    fitted ego stream's forecast (``model``: its mean path), the true one, or the last observed
    motion held; with ``spread``, a zero spread beside it (a certain prior)."""
    if source == PriorSource.model:
        if ego.kind != "fitted":
            raise ValueError("a learned ego stream's prior is its K futures (ego_prior)")
        prior = ego.norm(ego(ego_past).values[:, 0])
    elif source == PriorSource.true:
        if ego_future is None:
            raise ValueError("the true ego prior needs the batch's future ego motion")
        prior = ego.norm(ego_future)
    else:
        prior = ego.norm(ego_past[:, -1:]).expand(-1, ego.t_pred, -1)
    return with_spread(prior, None) if spread else prior


def fitted_prior(
    ego: nn.Module, ego_past: torch.Tensor, modes: int, scenes: Scenes | None
) -> torch.Tensor:
    """A fitted ego stream's ``modes`` futures of each row (B * modes, T, D), normalised: its
    mean path (mode 0) and draws of its residual Gaussian, drawn once per scene (None: once per
    row), so that every agent of a frame reads the same noisy ego futures."""
    past = ego_past if scenes is None else scenes.pasts(ego_past)
    paths = ego.norm(ego.residual_draws(past, modes)).flatten(0, 1)
    return paths if scenes is None else scenes.spread(paths, modes)


def forecast_boxes(
    box: nn.Module,
    ego: nn.Module | None,
    box_past: torch.Tensor,
    flow_past: torch.Tensor | None,
    ego_past: torch.Tensor | None,
    modes: int,
    sample: bool,
    modes_differ: bool,
    scene: torch.Tensor | None = None,
    prior: torch.Tensor | None = None,
    fitted_draws: bool = False,
) -> Forecast:
    """K modes of boxes (B, K, T, 4) px. With a learned ego stream, its K sampled futures
    (decoded once per ``scene``) are the box decoder's priors, one per mode; a fitted one's mean
    path or ``prior``, when given, conditions every mode instead (one future per row,
    ``fixed_prior``), or, with ``fitted_draws`` when sampling, the fitted stream's mean path and
    K - 1 draws around it, one per mode (``fitted_prior``); a box stream with ``prior_spread``
    reads the learned ego stream's spread beside each future. Box mode k has the probability of
    ego mode k where the ego stream gives its modes probabilities."""
    probabilities = None
    if prior is None and ego is not None:
        rows = box_past.shape[0]
        scenes = None if scene is None else Scenes.of(scene, rows, box_past.device)
        if ego.kind != "fitted":
            spread = box.prior_spread
            prior, probabilities = ego_prior(ego, ego_past, modes, sample, scenes, spread)
        elif fitted_draws and sample and modes > 1:
            prior = fitted_prior(ego, ego_past, modes, scenes)
        else:
            prior = fixed_prior(ego, PriorSource.model, ego_past, None)
    out = box(box_past, flow_past, prior, modes, sample=sample and box.gaussian)
    forecast = box.to_forecast(out, box_past, modes_differ)
    return forecast if probabilities is None else replace(forecast, probabilities=probabilities)
