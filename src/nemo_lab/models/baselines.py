"""The baselines a user would pick instead of a learned row: constant velocity for the ego
motion and for boxes (with or without linear scaling of the box size)."""

from __future__ import annotations

import torch
from torch import nn

from nemo_lab.core.geometry import xyxy_to_cxcywh
from nemo_lab.models.forecast import Forecast
from nemo_lab.models.registry import Steps, register_net


@register_net
class ConstVelEgo(nn.Module):
    """Repeat the last observed speed and yaw rate over the horizon."""

    kind = "fixed"

    def __init__(self, t_pred: Steps):
        super().__init__()
        self.t_pred = t_pred

    def forward(self, past: torch.Tensor) -> Forecast:
        values = past[:, -1:, :].expand(-1, self.t_pred, -1).unsqueeze(1).contiguous()
        return Forecast(values, values, None, modes_differ=False)


@register_net
class ConstVelBox(nn.Module):
    """Move the centre by its last observed step; with ``scaling`` also width and height
    (floored at 1 px), else keep the last size."""

    kind = "fixed"

    def __init__(self, t_pred: Steps, scaling: bool):
        super().__init__()
        self.t_pred, self.scaling = t_pred, scaling

    def forward(self, box_past: torch.Tensor) -> Forecast:
        values = floor_size(constant_velocity(box_past, self.t_pred, self.scaling)).unsqueeze(1)
        return Forecast(values, values, None, modes_differ=False)


def constant_velocity(box_past: torch.Tensor, t_pred: int, scaling: bool) -> torch.Tensor:
    """(B, t_pred, 4) centre x, centre y, width, height px: the last observed box moved by its
    last observed step each frame (width and height too with ``scaling``)."""
    last = xyxy_to_cxcywh(box_past[:, -1])
    step = last - xyxy_to_cxcywh(box_past[:, -2])
    if not scaling:
        step = torch.cat([step[:, :2], torch.zeros_like(step[:, 2:])], -1)
    ahead = torch.arange(1, t_pred + 1, dtype=last.dtype, device=last.device)
    return last[:, None] + ahead[None, :, None] * step[:, None]


def floor_size(boxes: torch.Tensor) -> torch.Tensor:
    """Widths and heights of (..., 4) cx cy w h boxes floored at 1 px."""
    return torch.cat([boxes[..., :2], boxes[..., 2:].clamp_min(1.0)], -1)
