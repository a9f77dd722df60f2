"""``nemo-lab bench [json=FILE] [quick=true]``: run every measurement, print it, save it."""

from __future__ import annotations

import platform
import tempfile
from typing import Any

import torch

from nemo_lab.bench.data import bench_data, bench_flow
from nemo_lab.bench.inference import bench_inference
from nemo_lab.bench.rows import row_config, row_tasks
from nemo_lab.bench.timing import matmul_peak_gflops, peak_rss_mb
from nemo_lab.bench.training import bench_training


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as handle:
            names = (line.split(":", 1)[1] for line in handle if line.startswith("model name"))
            return next(names).strip()
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def _table(rows: list[dict[str, Any]]) -> str:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    widths = {k: max(len(k), *(len(str(r.get(k, ""))) for r in rows)) for k in keys}
    lines = ["  ".join(k.ljust(widths[k]) for k in keys)]
    lines += ["  ".join(str(r.get(k, "")).ljust(widths[k]) for k in keys) for r in rows]
    return "\n".join(lines)


def measure(quick: bool) -> dict[str, Any]:
    repeats = 3 if quick else 9
    report: dict[str, Any] = {
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "cpu": _cpu(),
        "python": platform.python_version(),
        "matmul_peak_gflops": round(matmul_peak_gflops(), 2),
    }
    with tempfile.TemporaryDirectory() as cache:
        cfg = row_config("rnn_ae", cache, "data.synthetic.videos=40")
        tasks = row_tasks(cfg)
        box_dm, box_task = tasks["box"]
        agents = [1, 32] if quick else [1, 32, 128, 1024]
        report["inference"] = bench_inference(box_task, box_dm, agents, 10, repeats)
        for row in report["inference"]:
            share = row["batched_gflops"] / report["matmul_peak_gflops"]
            row["share_of_matmul_peak"] = round(share, 4)
        steps = 10 if quick else 40
        report["training"] = [
            bench_training("ego", tasks["ego"][1], tasks["ego"][0], steps),
            bench_training("joint", box_task, box_dm, steps),
        ]
    report["data"] = bench_data(quick)
    report["flow"] = bench_flow(1 if quick else 3)
    report["peak_rss_mb"] = peak_rss_mb()
    return report


def bench_command(json: str | None, quick: bool, compile: bool) -> int:
    report = measure(quick)
    print(f"torch {report['torch']}, {report['threads']} threads, {report['cpu']}")
    print(f"fp32 matmul peak (1024^3): {report['matmul_peak_gflops']} GFLOP/s\n")
    print("Inference, full NEMO RNN-AE, K=10, MC dropout on (median ms):")
    print(_table(report["inference"]), "\n")
    print("Training step, the default (CPU) sizing:")
    print(_table(report["training"]), "\n")
    print("Optical flow + ROI pooling of 10 boxes, rendered synthetic frames:")
    print(_table(report["flow"]), "\n")
    print("Data:")
    for row in report["data"]:
        print("  " + ", ".join(f"{k}={v}" for k, v in row.items()))
    print(f"\npeak memory (RSS): {report['peak_rss_mb']} MB")
    if json:
        from nemo_lab.core.files import atomic_write_json

        atomic_write_json(json, report)
    return 0
