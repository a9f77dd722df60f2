"""Training throughput of a task through its real data module: samples/s of full optimiser
steps against the time spent only fetching their batches (the data-wait share), and the
arithmetic of those steps as they run (a joint step decodes the ego stream once per scene)."""

from __future__ import annotations

import itertools
from contextlib import nullcontext
from typing import Any

import torch

from nemo_lab.bench.inference import forecast_flops
from nemo_lab.bench.timing import median_ms

# A training step's arithmetic: the forward's multiply-adds, then the backward's two products
# per layer (the gradients of its input and of its weights), each as large as the forward's.
BACKWARD_FACTOR = 3


def bench_training(
    name: str, task: Any, dm: Any, steps: int, bf16: bool = False, repeats: int = 3
) -> dict[str, Any]:
    """``bf16``: the forward under bfloat16 autocast (the backward follows its dtypes);
    ``repeats``: the passes timed after one of warm-up (their median)."""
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

    fetch = median_ms(fetch_all, repeats, warmup=1)
    total = median_ms(train_all, repeats, warmup=1)
    batches = list(itertools.islice(loader, steps))  # the same batches each pass: one epoch's
    sizes = [len(b) for b in batches]
    scenes = [_scenes(b) for b in batches]
    t_obs = int(dm.cfg.t_obs)
    flops = [  # a box task's ego stream runs once per scene of the batch
        BACKWARD_FACTOR * forecast_flops(task, size, 1, t_obs, scenes=n)
        for size, n in zip(sizes, scenes, strict=True)
    ]
    return {
        "task": name,
        "batch": round(sum(sizes) / len(sizes), 1),
        "scenes_per_batch": round(
            sum(n or size for size, n in zip(sizes, scenes, strict=True)) / len(batches), 1
        ),
        "steps": len(batches),  # fewer than asked where an epoch is shorter
        "samples_per_s": round(sum(sizes) / (total / 1000), 1),
        "step_ms": round(total / len(batches), 2),
        "data_wait_share": round(fetch / total, 4),
        "step_mflop": round(sum(flops) / len(flops) / 1e6, 2),
    }


def _scenes(batch: Any) -> int | None:
    """The distinct scenes of a batch (None: windows without scene ids, each its own)."""
    return None if batch.scene is None else len(torch.unique(batch.scene))
