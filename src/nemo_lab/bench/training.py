"""Training throughput of a task through its real data module: samples/s of full optimiser
steps against the time spent only fetching their batches (the data-wait share)."""

from __future__ import annotations

from contextlib import nullcontext
from typing import Any

import torch

from nemo_lab.bench.inference import forecast_flops
from nemo_lab.bench.timing import median_ms

# A training step's arithmetic: the forward's multiply-adds, then the backward's two products
# per layer (the gradients of its input and of its weights), each as large as the forward's.
BACKWARD_FACTOR = 3


def bench_training(name: str, task: Any, dm: Any, steps: int, bf16: bool = False) -> dict[str, Any]:
    """``bf16``: the forward under bfloat16 autocast (the backward follows its dtypes)."""
    task.train()
    optimizer = task.configure_optimizers()["optimizer"]
    task.log = lambda *args, **kwargs: None  # outside a Trainer: nothing to log to
    loader = dm.train_dataloader()

    def fetch_all() -> None:
        for i, _ in enumerate(loader):
            if i + 1 >= steps:
                break

    def train_all() -> None:
        for i, batch in enumerate(loader):
            with torch.autocast("cpu", torch.bfloat16) if bf16 else nullcontext():
                loss = task.training_step(batch, i)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            if i + 1 >= steps:
                break

    fetch = median_ms(fetch_all, 3, warmup=1)
    total = median_ms(train_all, 3, warmup=1)
    batch = loader.batch_size
    flops = BACKWARD_FACTOR * forecast_flops(task, batch, 1, int(dm.cfg.t_obs))
    return {
        "task": name,
        "batch": batch,
        "steps": steps,
        "samples_per_s": round(steps * batch / (total / 1000), 1),
        "step_ms": round(total / steps, 2),
        "data_wait_share": round(fetch / total, 4),
        "step_mflop": round(flops / 1e6, 2),
    }
