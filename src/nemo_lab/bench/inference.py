"""Forecast latency of a row's task: all agents and modes in one batched call against the
straightforward loop over agents and modes at batch size 1 (the same task, the same code),
eager and compiled, on the CPU and, when there is one, on a CUDA device; and the agents of one
scene (one frame, one ego past: one ego decode) against the same agents as independent
windows."""

from __future__ import annotations

import time
from contextlib import nullcontext
from dataclasses import replace
from typing import Any

import torch
from torch import nn

from nemo_lab.bench.timing import median_ms
from nemo_lab.data.batch import Batch


def agents_batch(dm: Any, agents: int, device: str = "cpu") -> Batch:
    """``agents`` real windows of the data module (repeated if it has fewer), each its own
    scene (no scene ids: every window decodes its own ego futures)."""
    windows = dm.sets["train"].windows
    batch = windows.select(torch.arange(agents) % len(windows))
    fields = {k: getattr(batch, k) for k in ("ego_past", "box_past", "flow_past", "video")}
    return Batch(**{k: None if v is None else v.to(device) for k, v in fields.items()})


def scene_batch(dm: Any, agents: int, device: str = "cpu") -> Batch:
    """``agents`` real windows seen in one frame: each its own boxes and flow, all one ego past
    (the first window's) and one scene id."""
    batch = agents_batch(dm, agents, device)
    ego_past = batch.ego_past[:1].expand(agents, -1, -1).contiguous()
    scene = torch.zeros(agents, dtype=torch.long, device=ego_past.device)
    return Batch(
        ego_past=ego_past,
        box_past=batch.box_past,
        flow_past=batch.flow_past,
        video=batch.video,
        scene=scene,
    )


def batched(task: Any, batch: Batch, k: int, bf16: bool = False) -> torch.Tensor:
    task.k = k
    device = (batch.box_past if batch.box_past is not None else batch.ego_past).device
    autocast = torch.autocast(device.type, torch.bfloat16) if bf16 else nullcontext()
    with torch.inference_mode(), autocast:
        values = task.forecast(batch).values
    if values.is_cuda:
        torch.cuda.synchronize()
    return values


def mode_ms(task: Any, dm: Any, agents: int, k: int, repeats: int) -> float:
    """One agent's one mode (ms) of a forecast of ``agents`` windows with ``k`` modes, batched."""
    task.eval()
    batch = agents_batch(dm, agents)
    return median_ms(lambda: batched(task, batch, k), repeats) / (agents * k)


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


def forecast_flops(task: Any, agents: int, k: int, t_obs: int, scenes: int | None = None) -> int:
    """Multiply-adds x 2 of the GRUs and linear layers of one batched forecast, as it runs:
    a box task's ego stream once per scene (``scenes``; default: one per agent), a stream whose
    K modes differ by their draws only decoding its mean once (``Decoder.can_share``); a
    fitted stream (no decoder) counts nothing."""
    nets = task.nets()
    modes = k if task.modes_differ else 1
    ego = nets.get("ego")
    ego_modes_differ = ego is not None and (ego.gaussian or ego.mc_dropout)
    total = 0
    for name, stream in nets.items():
        if not hasattr(stream, "decoder"):
            continue  # a fitted map (ridge's ego prior): one small float64 product, no GRU
        rows = scenes if name == "ego" and "box" in nets and scenes is not None else agents
        per_agent, per_mode = _stream_flops(stream, t_obs)
        shared = stream.decoder.can_share(bool(getattr(stream, "gaussian", False)), None)
        if name == "box" and ego_modes_differ:
            shared = False  # one ego future per mode: each mode its own rollout
        total += rows * (per_agent + (1 if shared else modes) * per_mode)
    return total


def _stream_flops(stream: nn.Module, t_obs: int) -> tuple[int, int]:
    """(per agent: the encoders, per decoded mode: the decoder) multiply-adds x 2."""
    per_agent = 0
    for encoder in (m for m in stream.children() if isinstance(m, nn.GRU)):
        per_agent += t_obs * _gru(encoder.input_size, encoder.hidden_size)
    embeds = [getattr(stream, n, None) for n in ("embed", "box_embed", "flow_embed")]
    per_agent += t_obs * sum(_linears(e) for e in embeds)
    dec = stream.decoder
    step = _gru(dec.cell.input_size, dec.cell.hidden_size) + _linears(dec.head)
    step += _linears(dec.spread_head)  # a Gaussian head's spreads from their own MLP
    step += _linears(dec.feedback_embed) + _linears(dec.prior_embed)
    return per_agent, stream.t_pred * step


def bench_scene(
    task: Any, dm: Any, agent_counts: list[int], k: int, repeats: int, compiled: Any = None
) -> list[dict[str, Any]]:
    """One row per agent count: the agents of one frame (one ego past) forecast together,
    their ego futures decoded once (``batched_ms``, ``compiled_ms``), against the same agents
    as independent windows (``windows_ms``), and the floor of the arithmetic that runs
    (``scene_mflop``; ``floor_ms`` is set against the peak by the caller)."""
    task.eval()
    t_obs = int(dm.cfg.t_obs)
    rows = []
    for agents in agent_counts:
        scene = scene_batch(dm, agents)
        windows = replace(scene, scene=None)
        ms = median_ms(lambda b=scene: batched(task, b, k), repeats)
        row: dict[str, Any] = {
            "agents": agents,
            "k": k,
            "batched_ms": round(ms, 2),
            "windows_ms": round(median_ms(lambda b=windows: batched(task, b, k), repeats), 2),
        }
        if compiled is not None:
            compiled.eval()
            batched(compiled, scene, k)
            row["compiled_ms"] = round(
                median_ms(lambda b=scene: batched(compiled, b, k), repeats), 2
            )
        best = min(ms, row.get("compiled_ms", ms))
        row["speedup"] = round(row["windows_ms"] / best, 2)
        row["scene_mflop"] = round(forecast_flops(task, agents, k, t_obs, scenes=1) / 1e6, 2)
        row["windows_mflop"] = round(forecast_flops(task, agents, k, t_obs) / 1e6, 2)
        rows.append(row)
    return rows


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
