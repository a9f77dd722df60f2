"""Forecast latency of a row's task: all agents and modes in one batched call against the
straightforward loop over agents and modes at batch size 1 (the same task, the same code),
eager and compiled, on the CPU and, when there is one, on a CUDA device."""

from __future__ import annotations

import time
from contextlib import nullcontext
from typing import Any

import torch
from torch import nn

from nemo_lab.bench.timing import median_ms
from nemo_lab.data.batch import Batch


def agents_batch(dm: Any, agents: int, device: str = "cpu") -> Batch:
    """``agents`` real windows of the data module (repeated if it has fewer)."""
    windows = dm.sets["train"].windows
    batch = windows.select(torch.arange(agents) % len(windows))
    fields = {k: getattr(batch, k) for k in ("ego_past", "box_past", "flow_past", "video")}
    return Batch(**{k: None if v is None else v.to(device) for k, v in fields.items()})


def batched(task: Any, batch: Batch, k: int, bf16: bool = False) -> torch.Tensor:
    task.k = k
    autocast = torch.autocast(batch.box_past.device.type, torch.bfloat16) if bf16 else nullcontext()
    with torch.inference_mode(), autocast:
        values = task.forecast(batch).values
    if values.is_cuda:
        torch.cuda.synchronize()
    return values


def reference(task: Any, batch: Batch, k: int) -> torch.Tensor:
    """A Python loop over agents and modes, one forecast of one mode each."""
    rows = []
    with torch.inference_mode():
        for a in range(len(batch)):
            one = batch.select(torch.tensor([a], device=batch.box_past.device))
            rows.append(torch.cat([task.forecast(one, modes=1).values for _ in range(k)], 1))
    return torch.cat(rows)


def _gru(inp: int, hidden: int) -> int:
    return 3 * (2 * inp * hidden + 2 * hidden * hidden) + 12 * hidden


def _linears(module: nn.Module | None) -> int:
    if module is None:
        return 0
    layers = (m for m in module.modules() if isinstance(m, nn.Linear))
    return sum(2 * m.in_features * m.out_features for m in layers)


def task_streams(task: Any) -> list[nn.Module]:
    """The learned streams a task runs: a box task's box (and ego) stream, an ego task's net."""
    return list(task.nets().values())


def forecast_flops(task: Any, agents: int, k: int, t_obs: int) -> int:
    """Multiply-adds x 2 of the GRUs and linear layers of one batched forecast."""
    per_agent, per_mode = 0, 0
    for stream in task_streams(task):
        for encoder in (m for m in stream.children() if isinstance(m, nn.GRU)):
            per_agent += t_obs * _gru(encoder.input_size, encoder.hidden_size)
        embeds = [getattr(stream, n, None) for n in ("embed", "box_embed", "flow_embed")]
        per_agent += t_obs * sum(_linears(e) for e in embeds)
        dec = stream.decoder
        step = _gru(dec.cell.input_size, dec.cell.hidden_size) + _linears(dec.head)
        step += _linears(dec.feedback_embed) + _linears(dec.prior_embed)
        per_mode += stream.t_pred * step
    return agents * per_agent + agents * k * per_mode


def bench_inference(
    task: Any,
    dm: Any,
    agent_counts: list[int],
    k: int,
    repeats: int,
    compiled: Any = None,
    device: str = "cpu",
    bf16: bool = False,
    reference_upto: int = 128,
) -> list[dict[str, Any]]:
    """One row per agent count: ``batched_ms`` (eager), ``reference_ms`` and ``speedup`` (up
    to ``reference_upto`` agents), ``compiled_ms`` and ``compile_s`` (the first compiled call,
    shape by shape) when ``compiled`` (the same task with compiled decoders) is given."""
    task.eval()
    t_obs = int(dm.cfg.t_obs)
    rows = []
    for agents in agent_counts:
        batch = agents_batch(dm, agents, device)
        ms = median_ms(lambda b=batch: batched(task, b, k, bf16), repeats)
        row: dict[str, Any] = {
            "device": device,
            "agents": agents,
            "k": k,
            "batched_ms": round(ms, 2),
        }
        if agents <= reference_upto:
            ref = median_ms(lambda b=batch: reference(task, b, k), max(1, repeats // 3), warmup=1)
            row.update(reference_ms=round(ref, 2), speedup=round(ref / ms, 1))
        if compiled is not None:
            compiled.eval()
            start = time.perf_counter()
            batched(compiled, batch, k, bf16)
            row["compile_s"] = round(time.perf_counter() - start, 2)
            row["compiled_ms"] = round(
                median_ms(lambda b=batch: batched(compiled, b, k, bf16), repeats), 2
            )
        flops = forecast_flops(task, agents, k, t_obs)
        best = min(ms, row.get("compiled_ms", ms))
        row.update(
            agents_per_s=round(agents / (best / 1000), 1),
            batched_gflops=round(flops / (best / 1000) / 1e9, 3),
            forecast_mflop=round(flops / 1e6, 2),
        )
        rows.append(row)
    return rows
