"""What both tasks share: the divergence guard, the optimiser with its step learning-rate
schedule, and the minADE/minFDE-against-K results."""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from nemo_lab.core.errors import TrainingDivergedError
from nemo_lab.metrics import MinErrorCurve


def check_finite(loss: torch.Tensor, name: str, epoch: int, step: int) -> None:
    """Stop the run at the step a loss turns NaN/inf instead of training on garbage."""
    if not torch.isfinite(loss):
        raise TrainingDivergedError(
            f"{name} became {loss.item()} at epoch {epoch}, global step {step}; "
            "lower the learning rate or check the data for outliers"
        )


def _step_schedule(step_epochs: int, gamma: float):
    return lambda epoch: gamma ** (epoch // step_epochs)


def rmsprop_with_steps(groups: list[tuple[nn.Module, float, int, float]]) -> dict[str, Any]:
    """RMSProp over ``(module, lr, step_epochs, gamma)`` groups, each lr multiplied by its gamma
    every ``step_epochs`` epochs (paper, V-B), as Lightning's ``configure_optimizers`` wants."""
    optimizer = torch.optim.RMSprop(
        [{"params": list(module.parameters()), "lr": lr} for module, lr, _, _ in groups]
    )
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimizer, [_step_schedule(step, gamma) for _, _, step, gamma in groups]
    )
    return {"optimizer": optimizer, "lr_scheduler": {"scheduler": schedule, "interval": "epoch"}}


def curve_results(curve: MinErrorCurve, digits: int) -> dict[str, list[float]] | None:
    """The curve's minADE / minFDE for K = 1 .. max_k, rounded; None if it saw no data."""
    if not curve.update_called:
        return None
    return {k: [round(float(x), digits) for x in v] for k, v in curve.compute().items()}
