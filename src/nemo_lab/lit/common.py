"""What both tasks share: the divergence guard and the step learning-rate schedule."""

from __future__ import annotations

import torch

from nemo_lab.errors import TrainingDivergedError


def check_finite(loss: torch.Tensor, name: str, epoch: int, step: int) -> None:
    """Stop the run at the step a loss turns NaN/inf instead of training on garbage."""
    if not torch.isfinite(loss):
        raise TrainingDivergedError(
            f"{name} became {loss.item()} at epoch {epoch}, global step {step}; "
            "lower the learning rate or check the data for outliers"
        )


def step_schedule(step_epochs: int, gamma: float):
    """Multiply the learning rate by ``gamma`` every ``step_epochs`` epochs (paper, V-B)."""
    return lambda epoch: gamma ** (epoch // step_epochs)
