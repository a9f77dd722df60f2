"""A run's figures: which test windows to show and what to draw for them (``viz`` draws)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from nemo_lab.core.geometry import xyxy_to_cxcywh
from nemo_lab.core.runfolder import MAX_LOG_BYTES, stage_logs
from nemo_lab.core.tables import csv_rows
from nemo_lab.data.batch import Batch
from nemo_lab.lit.task import stream_monitor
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


def training_curves(run_folder: Path) -> dict[str, dict[str, Any]]:
    """Per training stage, from its CSV log (the latest attempt): for the training loss, the
    validation loss and the validation top-1 ADE that picks the checkpoint, the epochs (1 =
    after the first) at which each was logged and its values; and the ADE's unit."""
    stages = {}
    for stage in ("ego", "box", "joint"):
        attempts = stage_logs(run_folder, stage)
        if not attempts:
            continue
        header, lines = csv_rows(attempts[-1], "csv log", limit=MAX_LOG_BYTES)
        rows = [dict(zip(header, row, strict=True)) for _, row in lines]
        unit = "m" if stage == "ego" else "px"
        columns = {
            "train/loss": ("train/loss",),
            "val/loss": ("val/loss",),
            "val/ade": (stream_monitor("ego" if stage == "ego" else "box"),),
        }
        series: dict[str, Any] = {"unit": unit}
        for key, names in columns.items():
            epochs, values = [], []
            for epoch in sorted({int(r["epoch"]) for r in rows if r.get("epoch")}):
                at = [
                    float(r[c])
                    for r in rows
                    for c in names
                    if r.get(c) and r.get("epoch") and int(r["epoch"]) == epoch
                ]
                if at:
                    epochs.append(epoch + 1)
                    values.append(at[-1] if key == "val/ade" else sum(at) / len(at))
            series[key] = {"epoch": epochs, "value": values}
        stages[stage] = series
    return stages
