"""``nemo-lab bench [json=FILE] [quick=true] [compile=true]``: run every measurement, print it,
save it. Eager and compiled are measured in the same run, each beside the matmul peak of this
machine now; ``quick`` (under a minute) skips the compiled path, the bfloat16 autocast figures
and the sweep projections (``make tables``; ``make table-kitti``, measured on KITTI's own data
where it is there). bfloat16 is measured, not used: the sweeps run in float32."""

from __future__ import annotations

import logging
import platform
import tempfile
from typing import Any

import torch

from nemo_lab.bench.data import bench_data, bench_flow
from nemo_lab.bench.inference import agents_batch, batched, bench_inference, bench_scene
from nemo_lab.bench.rows import row_config, row_tasks
from nemo_lab.bench.sweeps import kitti_projection, synthetic_projection
from nemo_lab.bench.timing import against_peak, matmul_peak_gflops, median_ms, peak_rss_mb
from nemo_lab.bench.training import bench_training
from nemo_lab.core.cpus import check_threads
from nemo_lab.core.errors import DataError
from nemo_lab.core.files import atomic_write_json, read_json
from nemo_lab.core.outputs import replaceable_file
from nemo_lab.core.provenance import git_revision

log = logging.getLogger(__name__)

K = 10
STAGE_KINDS = ("ego", "box", "joint")  # at the CPU profile's sizes: what the sweeps run
# Both streams' spreads as rows of the means' head, their gradient into the decoder state (the
# heads before the spreads had their own MLP): the default's MLP cost, measured in the same run.
SHARED_SPREAD_HEAD = (
    "ego.spread_gradient=1.0",
    "ego.spread_hidden=0",
    "box.spread_gradient=1.0",
    "box.spread_hidden=0",
)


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


def _training(
    quick: bool,
    compiled: bool,
    cache: str,
    overrides: tuple[str, ...] = ("data.synthetic.videos=40",),
) -> list[dict[str, Any]]:
    """Training throughput of each stage kind: ego, box alone (a row without a prior), joint,
    at the CPU profile's batch; the joint step with the spreads from the means' head
    (``SHARED_SPREAD_HEAD``); the joint step on batches of whole scenes
    (``data.train_batches=scenes``: the ego stream decoded once per frame); the joint step at
    ``profile=kitti``'s batch (labelled ``joint, batch B``), where per-operator overhead weighs
    most; and (not ``quick``) the joint step under bfloat16 autocast, eager."""
    steps = 10 if quick else 40
    kinds = [  # (label, experiment, overrides, also in quick mode)
        ("ego", "ego/rnn_ae", (), True),
        ("box", "rnn_np", (), False),
        ("joint", "rnn_ae", (), True),
        ("joint, spreads from the means' head", "rnn_ae", SHARED_SPREAD_HEAD, True),
        ("joint, batches of whole scenes", "rnn_ae", ("data.train_batches=scenes",), True),
        ("joint, batch {batch}", "rnn_ae", ("profile=kitti",), False),
    ]
    runs = [
        (label, experiment, extra, compile_, False)
        for label, experiment, extra, in_quick in kinds
        if in_quick or not quick
        for compile_ in ((False, True) if compiled else (False,))
    ]
    if not quick:
        runs.append(("joint", "rnn_ae", (), False, True))
    rows = []
    for label, experiment, extra, compile_, bf16 in runs:
        switch = f"compile={str(compile_).lower()}"
        cfg = row_config(experiment, cache, *overrides, *extra, switch)
        dm, task = row_tasks(cfg)["ego" if label == "ego" else "box"]
        name = label.format(batch=dm.batch_size)
        row = bench_training(name, task, dm, steps, bf16)
        rows.append({"task": name, "compiled": compile_, "bf16": bf16, **row})
    return rows


def _bf16_column(rows: list[dict[str, Any]], task: Any, dm: Any, repeats: int) -> None:
    """``bf16_ms``: each inference row's eager forecast under bfloat16 autocast."""
    for row in rows:
        batch = agents_batch(dm, row["agents"])
        row["bf16_ms"] = round(median_ms(lambda b=batch: batched(task, b, K, True), repeats), 2)


def measure(quick: bool, compiled: bool) -> dict[str, Any]:
    repeats = 3 if quick else 9
    compiled = compiled and not quick
    report: dict[str, Any] = {
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "cpu": _cpu(),
        "python": platform.python_version(),
        "revision": git_revision(),  # None for an installed package, -dirty for changed sources
        "matmul_peak_gflops": round(matmul_peak_gflops(), 2),
        "matmul_peak_bf16_gflops": round(matmul_peak_gflops(dtype=torch.bfloat16), 2),
    }
    with tempfile.TemporaryDirectory() as cache:
        cfg = row_config("rnn_ae", cache, "data.synthetic.videos=40")
        tasks = row_tasks(cfg)
        box_dm, box_task = tasks["box"]
        twin = None
        if compiled:
            twin = row_tasks(
                row_config("rnn_ae", cache, "data.synthetic.videos=40", "compile=true")
            )
            twin = twin["box"][1]
            twin.load_state_dict(box_task.state_dict())
        agents = [1, 32] if quick else [1, 32, 128, 1024]
        paths = "eager and compiled" if compiled else "eager"
        log.info("bench: inference at %s agents, %s", agents, paths)
        report["inference"] = bench_inference(box_task, box_dm, agents, K, repeats, twin)
        if not quick:
            _bf16_column(report["inference"], box_task, box_dm, repeats)
        peak = report["matmul_peak_gflops"]
        for row in report["inference"]:
            fastest = min(row["batched_ms"], row.get("compiled_ms", row["batched_ms"]))
            row.update(against_peak(row["forecast_mflop"], fastest, peak))
        scene_agents = [32] if quick else [8, 32, 128]
        log.info("bench: the agents of one scene at %s agents", scene_agents)
        report["scene"] = bench_scene(box_task, box_dm, scene_agents, K, repeats, twin)
        for row in report["scene"]:
            fastest = min(row["batched_ms"], row.get("compiled_ms", row["batched_ms"]))
            row.update(against_peak(row["scene_mflop"], fastest, peak))
        report["gpu"] = _gpu(box_task, box_dm, repeats)
        log.info("bench: training steps of each stage kind")
        report["training"] = _training(quick, compiled, cache)
        for row in report["training"]:  # a bfloat16 step against the bfloat16 peak
            own = report["matmul_peak_bf16_gflops"] if row["bf16"] else peak
            row.update(against_peak(row["step_mflop"], row["step_ms"], own))
        if not quick:  # the sweeps' own path: eager (the Makefile's default)
            log.info("bench: the table sweeps projected")
            steps = {
                r["task"]: r["step_ms"]
                for r in report["training"]
                if not (r["compiled"] or r["bf16"]) and r["task"] in STAGE_KINDS
            }
            report["sweep_projection"] = synthetic_projection(report, steps, tasks["ego"], cache, K)
            report["kitti_projection"] = kitti_projection(report, cache, K)
    log.info("bench: data preparation, then optical flow")
    report["data"] = bench_data(quick)
    report["flow"] = bench_flow(1 if quick else 3)
    report["peak_rss_mb"] = peak_rss_mb()
    # read again at the end: the shares above use the start's; this machine's drifts over a run
    report["matmul_peak_gflops_end"] = round(matmul_peak_gflops(), 2)
    return report


def _gpu(task: Any, dm: Any, repeats: int) -> list[dict[str, Any]] | str:
    """The same inference rows on a CUDA device (fp32 and bf16 autocast), or why not."""
    if not torch.cuda.is_available():
        return "skipped: no CUDA device"
    task = task.to("cuda")
    rows = []
    for bf16 in (False, True):
        for row in bench_inference(
            task, dm, [1, 32, 128, 1024], K, repeats, device="cuda", bf16=bf16, reference_upto=32
        ):
            rows.append({**row, "bf16": bf16, "gpu": torch.cuda.get_device_name()})
    task.to("cpu")
    return rows


def _is_report(path: Any) -> bool:
    """An earlier bench report: a JSON object holding the fp32 peak it measured."""
    try:
        report = read_json(path)
    except DataError:
        return False
    return isinstance(report, dict) and "matmul_peak_gflops" in report


def bench_command(json: str | None, quick: bool, compile: bool, threads: int) -> int:
    check_threads(threads)
    logging.basicConfig(level=logging.INFO, format="%(message)s")  # progress, on stderr
    if json:  # refused now, not after minutes of measuring
        json = str(replaceable_file(json, "json", _is_report, "bench report"))
    if threads:
        torch.set_num_threads(threads)
    report = measure(quick, compile)
    print(f"torch {report['torch']}, {report['threads']} threads, {report['cpu']}")
    print(f"revision {report['revision']}")
    print(
        f"matmul peak (1024^3): fp32 {report['matmul_peak_gflops']} GFLOP/s, "
        f"bf16 {report['matmul_peak_bf16_gflops']} GFLOP/s\n"
    )
    print(f"Inference, full NEMO RNN-AE, K={K}, MC dropout on (median ms):")
    print(_table(report["inference"]), "\n")
    print(f"The agents of one scene (one ego past, one ego decode), K={K}, against the same")
    print("agents as independent windows (median ms):")
    print(_table(report["scene"]), "\n")
    if isinstance(report["gpu"], list):
        print("The same on the GPU:")
        print(_table(report["gpu"]), "\n")
    else:
        print(f"GPU: {report['gpu']}\n")
    print("Training steps, the default (CPU) sizing:")
    print(_table(report["training"]), "\n")
    if "sweep_projection" in report:
        synthetic = report["sweep_projection"]
        print(f"one agent's one forecast mode (ms): {synthetic['mode_ms']}")
        print("Table sweeps, projected from these figures (and at the arithmetic floor):")
        print(_table(synthetic["sweeps"]), "\n")
        kitti = report["kitti_projection"]
        if isinstance(kitti, dict):
            print("KITTI fold 0 at profile=kitti's sizes, training steps (eager):")
            print(_table(kitti["steps"]))
            print(f"one agent's one forecast mode (ms): {kitti['mode_ms']}\n")
            print("The same steps at F times the batch (F stages trained as one; member_ms: a")
            print("stage's share of the step, gain: against the step alone, timed in turn):")
            print(_table(kitti["batching"]), "\n")
            print("make table-kitti, projected from these figures (F_batched: every training step")
            print("at its F-fold share; forecasts: training free; and at the arithmetic floor):")
            print(_table(kitti["sweeps"]), "\n")
        else:
            print(f"make table-kitti projection: {kitti}\n")
    print("Optical flow + ROI pooling of 10 boxes, rendered synthetic frames:")
    print(_table(report["flow"]), "\n")
    print("Data:")
    for row in report["data"]:
        print("  " + ", ".join(f"{k}={v}" for k, v in row.items()))
    print(f"\npeak memory (RSS): {report['peak_rss_mb']} MB")
    print(f"fp32 matmul peak at the end: {report['matmul_peak_gflops_end']} GFLOP/s")
    if json:
        atomic_write_json(json, report)
    return 0
