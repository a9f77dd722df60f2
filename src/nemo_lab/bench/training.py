"""Training throughput of a task through its real data module: samples/s of full optimiser
steps against the time spent only fetching their batches (the data-wait share)."""

from __future__ import annotations

from typing import Any

from nemo_lab.bench.timing import median_ms


def bench_training(name: str, task: Any, dm: Any, steps: int) -> dict[str, Any]:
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
            loss = task.training_step(batch, i)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            if i + 1 >= steps:
                break

    fetch = median_ms(fetch_all, 3, warmup=1)
    total = median_ms(train_all, 3, warmup=1)
    batch = loader.batch_size
    return {
        "task": name,
        "batch": batch,
        "steps": steps,
        "samples_per_s": round(steps * batch / (total / 1000), 1),
        "step_ms": round(total / steps, 2),
        "data_wait_share": round(fetch / total, 4),
    }
