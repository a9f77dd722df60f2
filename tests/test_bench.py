"""The benchmark's batched path gives the reference loop's numbers; the benchmark runs."""

from __future__ import annotations

import torch

from nemo_lab.run.bench import (
    _inputs,
    bench_inference,
    forecast_batched,
    forecast_flops,
    forecast_reference,
    nemo_models,
)


def test_batched_forecast_equals_the_reference_loop_in_deterministic_mode():
    torch.manual_seed(0)
    ego, box = nemo_models(hidden=16, embed=8)
    ego.dropout.mc = box.dropout.mc = False
    inputs = _inputs(5)
    batched = forecast_batched(ego, box, inputs, k=3, sample=False)
    reference = forecast_reference(ego, box, inputs, k=3, sample=False)
    assert batched.shape == (5, 3, 20, 4)
    torch.testing.assert_close(batched, reference, rtol=1e-5, atol=1e-4)


def test_inference_benchmark_reports_speedup_and_flops():
    rows = bench_inference([2], k=2, repeats=1)
    assert rows[0]["agents"] == 2 and rows[0]["speedup"] > 0
    assert rows[0]["forecast_mflop"] == round(forecast_flops(2, 2) / 1e6, 2)
