"""A run's figures: which test windows to show and what to draw for them (``viz`` draws)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from nemo_lab.core.geometry import xyxy_to_cxcywh
from nemo_lab.core.runfolder import MAX_LOG_BYTES
from nemo_lab.core.tables import csv_rows
from nemo_lab.data.batch import Batch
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
    results: dict[str, Any] | None = None,
) -> None:
    """Ego forecasts with +-1 sigma, box modes around their track, min error vs K, training
    curves, and the reliability of each stream's distribution over the horizon."""
    from nemo_lab.viz.figures import (
        box_forecast_figure,
        ego_forecast_figure,
        min_error_vs_k_figure,
        reliability_figure,
        training_curves_figure,
    )

    if ego_task is not None and ego_task.in_metres:
        ego_task.eval()
        test = ego_dm.sets["test"].windows
        past, future = test.ego_past, test.ego_future
        pick = examples(future[..., 1].abs().sum(1) + (future[:, -1, 0] - past[:, -1, 0]).abs())
        lines = {"Const-Vel": (ConstVelEgo(future.shape[1])(past[pick]).values[:, 0].numpy(), None)}
        forecast = ego_task.forecast(Batch(ego_past=past[pick]))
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
        forecast = box_task.forecast(batch)
        order = torch.argsort(forecast.mode_scores(box_task.min_variance), 1, descending=True)
        box_forecast_figure(
            folder / "box_forecast.png",
            box_dm.data.image_size,
            xyxy_to_cxcywh(batch.box_past).numpy(),
            target[pick].numpy(),
            forecast.values.numpy(),
            name,
            ranks=torch.argsort(order, 1).numpy(),
        )
    for stream, unit in (("box", "px"), ("ego", "m")):
        if curves.get(stream):
            min_error_vs_k_figure(
                folder / f"min_error_vs_k_{stream}.png", {name: curves[stream]}, unit
            )
    stages = training_curves(folder.parent)
    if stages:
        training_curves_figure(folder / "training_curves.png", stages)
    tasks = {"ego": ego_task, "box": box_task}
    shown = {s: r["reliability"] for s, r in (results or {}).items() if r.get("reliability")}
    if shown:
        dt = {s: float(tasks[s].dt) for s in shown}
        reliability_figure(folder / "reliability.png", shown, dt)


def training_curves(run_folder: Path) -> dict[str, dict[str, list]]:
    """Per training stage, from its CSV log (the latest attempt): epoch, train and validation
    loss, and the validation ADE."""
    stages = {}
    for stage in ("ego", "box", "joint"):
        attempts = sorted((run_folder / "csv" / stage).glob("attempt_*/metrics.csv"))
        if not attempts:
            continue
        header, lines = csv_rows(attempts[-1], "csv log", limit=MAX_LOG_BYTES)
        rows = [dict(zip(header, row, strict=True)) for _, row in lines]
        series: dict[str, list] = {"epoch": [], "train/loss": [], "val/loss": [], "val/ade": []}
        for epoch in sorted({int(r["epoch"]) for r in rows if r.get("epoch")}):
            series["epoch"].append(epoch)
            at = [r for r in rows if r.get("epoch") and int(r["epoch"]) == epoch]
            for key, column in (("train/loss", "train/loss"), ("val/loss", "val/loss")):
                values = [float(r[column]) for r in at if r.get(column)]
                if values:
                    series[key].append(sum(values) / len(values))
            ade = [float(r[c]) for r in at for c in ("val/ade_px", "val/ade_m") if r.get(c)]
            if ade:
                series["val/ade"].append(ade[-1])
        series["unit"] = "px" if stage != "ego" else "m"
        stages[stage] = series
    return stages
