"""The two streams composed, as NEMO does: ego mode k conditions box mode k."""

from __future__ import annotations

import torch
from torch import nn

from nemo_lab.models.forecast import Forecast


def forecast_boxes(
    box: nn.Module,
    ego: nn.Module | None,
    box_past: torch.Tensor,
    flow_past: torch.Tensor | None,
    ego_past: torch.Tensor | None,
    modes: int,
    sample: bool,
    modes_differ: bool,
) -> Forecast:
    """K modes of boxes (B, K, T, 4) px. With an ego stream, its K sampled futures (aleatoric
    rows draw, when ``sample``) are the box decoder's priors, one per mode."""
    prior = None
    if ego is not None:
        prior = ego(ego_past, modes, sample=sample and ego.gaussian).values
    out = box(box_past, flow_past, prior, modes, sample=sample and box.gaussian)
    return box.to_forecast(out, box_past, modes_differ)
