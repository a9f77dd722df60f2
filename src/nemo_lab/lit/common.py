"""The helpers of the tasks' hooks: the divergence guard, the training-step logging rule,
optimisers built from their configs (one optimiser, one parameter group per stream, each with
its own schedule), the per-batch reseeding callback, the progress bar, compiled decoders, the
scheduled-sampling probability, and the minADE/minFDE-against-K results."""

from __future__ import annotations

from typing import Any

import lightning as L
import torch
from torch import nn

from nemo_lab.core.errors import TrainingDivergedError
from nemo_lab.core.instantiate import build
from nemo_lab.core.seeding import reseed, seed_for
from nemo_lab.metrics import MinErrorCurve


def check_finite(loss: torch.Tensor, name: str, epoch: int, step: int) -> None:
    """Stop the run at the step a loss turns NaN/inf instead of training on garbage."""
    if not torch.isfinite(loss):
        raise TrainingDivergedError(
            f"{name} became {loss.item()} at epoch {epoch}, global step {step}; "
            "lower the learning rate or check the data for outliers"
        )


def log_training_step(
    module: L.LightningModule, values: dict[str, torch.Tensor | None], batch_size: int
) -> None:
    """Log a training step's losses (``None``: not this row) on the steps where someone reads
    them: every step while a progress bar shows ``train/loss``, else the steps a logger writes
    (Lightning's rule: every ``log_every_n_steps``-th, the stopping one, all in a fast dev
    run). ``self.log`` costs about a millisecond a call at our model sizes, a few percent of a
    CPU training step, for values Lightning would otherwise drop unwritten. Outside a
    Trainer (the benchmark steps the task itself) nothing reads them."""
    try:
        trainer = module.trainer
    except RuntimeError:
        return
    every = trainer.log_every_n_steps
    written = bool(trainer.loggers) and (
        bool(trainer.fast_dev_run)
        or trainer.should_stop
        or (every > 0 and (module.global_step + 1) % every == 0)
    )
    if not written and trainer.progress_bar_callback is None:
        return
    for name, value in values.items():
        if value is not None:
            module.log(name, value.detach(), prog_bar=name == "train/loss", batch_size=batch_size)


def own_training_settings(net: nn.Module, *settings: dict | None) -> tuple[dict | None, ...]:
    """A stream's optimiser and schedule settings as its task stores them: None for a net that
    does not train (a baseline). A profile sets them for the learned rows; a baseline that kept
    them would store settings that name nothing, and its checkpoint could not be read back."""
    return settings if net.kind == "network" else (None,) * len(settings)


def optimisers(groups: list[tuple[str, nn.Module, dict, dict]]) -> dict[str, Any]:
    """One optimiser over ``(name, module, optimizer config, lr schedule config)`` groups.

    Each optimizer config is a ``_partial_`` torch.optim config; all must name the same class
    (one optimiser steps them), their arguments become each group's settings. Each schedule is a
    per-epoch lr factor (``lit.schedules``), applied per group by one ``LambdaLR``.
    """
    partials = [build(opt, f"{name}.optimizer") for name, _, opt, _ in groups]
    kinds = {p.func for p in partials}
    if len(kinds) != 1:
        names = sorted(k.__name__ for k in kinds)
        raise ValueError(f"the streams trained together need one optimiser class, got {names}")
    optimizer = kinds.pop()(
        [  # named by stream, so the learning-rate monitor logs lr-RMSprop/box, not /pg1
            {"params": list(m.parameters()), "name": name, **p.keywords}
            for (name, m, _, _), p in zip(groups, partials, strict=True)
        ]
    )
    factors = [build(schedule, f"{name}.lr_schedule") for name, _, _, schedule in groups]
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, factors)
    return {"optimizer": optimizer, "lr_scheduler": {"scheduler": schedule, "interval": "epoch"}}


class StepSeed(L.Callback):
    """Reseed every random stream (torch, numpy, Python) before each training batch from
    (seed, stage, epoch, batch) and before each validation pass from (seed, stage, epoch):
    dropout masks and sampled noise never depend on what ran before in the process (a
    validation, a data loader drawing its base seed, a resume), so a run resumed from any
    checkpoint trains on the very numbers the uninterrupted run did, and training does not
    depend on validation (``run.replay``)."""

    def __init__(self, seed: int, stage: str):
        self.seed, self.stage = seed, stage

    def on_train_batch_start(
        self, trainer: L.Trainer, pl_module: L.LightningModule, batch: Any, batch_idx: int
    ) -> None:
        reseed(seed_for(self.seed, self.stage, trainer.current_epoch, batch_idx))

    def on_validation_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        reseed(seed_for(self.seed, self.stage, "validation", trainer.current_epoch))


def progress_bar() -> L.Callback:
    """Lightning's progress bar (Rich where installed) without the logger version ``v_num``:
    ours is the stage and attempt (``joint/attempt_1``), which the bar would cut to ``pt_1``."""
    from lightning.pytorch.callbacks import RichProgressBar, TQDMProgressBar
    from lightning.pytorch.utilities.imports import _RICH_AVAILABLE

    base = RichProgressBar if _RICH_AVAILABLE else TQDMProgressBar

    class StageProgressBar(base):
        def get_metrics(self, trainer: L.Trainer, pl_module: L.LightningModule) -> dict:
            metrics = super().get_metrics(trainer, pl_module)
            metrics.pop("v_num", None)
            return metrics

    return StageProgressBar()


DECODER_RECOMPILE_LIMIT = 64  # distinct decoder graphs a process may compile (see below)


def compile_decoders(*nets: nn.Module | None) -> None:
    """``torch.compile`` each learned stream's autoregressive decoder (the per-operator cost of
    its 20-step loop); inductor draws random numbers as eager does (``fallback_random``), so a
    compiled run differs from the eager one only by float rounding. Both streams' decoders share
    one ``forward`` and each stage decodes several shapes (training, validation and test
    batches, K and the curve's 20 modes), so the recompile limit is raised from dynamo's 8:
    past the limit dynamo silently decodes in eager mode."""
    import torch._dynamo.config as dynamo
    import torch._inductor.config as inductor

    inductor.fallback_random = True
    dynamo.recompile_limit = max(dynamo.recompile_limit, DECODER_RECOMPILE_LIMIT)
    for net in nets:
        if net is not None and net.kind == "network":
            net.decoder.compile()


def teacher_probability(schedule: list[float] | None, epoch: int, epochs: int) -> float | None:
    """The probability of feeding the truth at ``epoch`` of ``epochs``: linear from
    ``schedule[0]`` to ``schedule[1]`` (scheduled sampling); None without a schedule."""
    if schedule is None:
        return None
    start, end = schedule
    return start + (end - start) * min(1.0, epoch / max(1, epochs - 1))


def curve_results(curve: MinErrorCurve, digits: int) -> dict[str, list[float]] | None:
    """The curve's minADE / minFDE for K = 1 .. max_k, rounded; None if it saw no data."""
    if not curve.update_called:
        return None
    return {k: [round(float(x), digits) for x in v] for k, v in curve.compute().items()}
