"""Learning-rate schedules as per-epoch factors (callable objects, so a checkpoint stores them
and a stage with two parameter groups, the joint stage, can give each group its own)."""

from __future__ import annotations


class StepDecay:
    """lr factor ``factor ** (epoch // every_epochs)``: the paper's step schedule."""

    def __init__(self, every_epochs: int, factor: float):
        # a factor over 1 grows the lr without end; every nan epochs made every lr nan
        whole = not isinstance(every_epochs, bool) and float(every_epochs).is_integer()
        if not (whole and every_epochs >= 1) or not 0 < factor <= 1:
            raise ValueError(
                f"StepDecay needs a whole every_epochs >= 1 and a factor in (0, 1], got "
                f"{every_epochs}, {factor}"
            )
        self.every_epochs, self.factor = every_epochs, factor

    def __call__(self, epoch: int) -> float:
        return self.factor ** (epoch // self.every_epochs)
