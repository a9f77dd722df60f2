"""A run's figures: which test windows to show and what to draw for them (``viz`` draws)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from nemo_lab.core.geometry import xyxy_to_cxcywh
from nemo_lab.models.baselines import ConstVelEgo


def examples(score: torch.Tensor, count: int = 3) -> torch.Tensor:
    """Indices of the most interesting windows: the highest, a middle and the lowest score."""
    order = torch.argsort(score, descending=True)
    return order[torch.tensor([0, len(order) // 2, len(order) - 1])][:count]


@torch.no_grad()
def write_figures(
    folder: Path,
    name: str,
    ego_task: Any,
    ego_dm: Any,
    box_task: Any,
    box_dm: Any,
    curves: dict[str, Any],
) -> None:
    """Ego forecasts with +-1 sigma, box modes around their track, min error vs K."""
    from nemo_lab.viz.figures import box_forecast_figure, ego_forecast_figure, min_error_vs_k_figure

    if ego_task is not None and ego_task.in_metres:
        ego_task.eval()
        test = ego_dm.sets["test"].windows
        past, future = test.ego_past, test.ego_future
        pick = examples(future[..., 1].abs().sum(1) + (future[:, -1, 0] - past[:, -1, 0]).abs())
        lines = {"Const-Vel": (ConstVelEgo(future.shape[1])(past[pick]).values[:, 0].numpy(), None)}
        forecast = ego_task.forecast(past[pick])
        predictive = forecast.predictive(0)
        if predictive is None:
            lines[name] = (forecast.values[:, 0].numpy(), None)
        else:
            mean, cov = predictive
            std = torch.sqrt(torch.diagonal(cov, dim1=-2, dim2=-1).clamp_min(0))
            lines[name] = (mean.numpy(), std.numpy())
        ego_forecast_figure(
            folder / "ego_forecast.png",
            ego_task.dt,
            past[pick].numpy(),
            future[pick].numpy(),
            lines,
        )
    if box_task is not None:
        box_task.eval()
        test = box_dm.sets["test"].windows
        target = xyxy_to_cxcywh(test.box_future)
        motion = torch.linalg.vector_norm(target[:, -1, :2] - target[:, 0, :2], dim=-1)
        pick = examples(motion)
        batch = test.select(pick)
        modes = box_task.forecast(batch).values
        box_forecast_figure(
            folder / "box_forecast.png",
            box_dm.data.image_size,
            xyxy_to_cxcywh(batch.box_past).numpy(),
            target[pick].numpy(),
            modes.numpy(),
            name,
        )
    for stream, unit in (("box", "px"), ("ego", "m")):
        if curves.get(stream):
            min_error_vs_k_figure(
                folder / f"min_error_vs_k_{stream}.png", {name: curves[stream]}, unit
            )
