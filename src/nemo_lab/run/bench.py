"""``python -m nemo_lab.run.bench [--json FILE] [--quick]``: speed figures, each beside its baseline
measured in the same run.

1. Inference of full NEMO (RNN-AE: ego + boxes, K modes, eval with MC dropout) for B agents:
   the batched path (encode each past once, decode all agents x modes as one batch) against a
   reference loop over agents and modes at batch size 1 calling the same modules; achieved
   GFLOP/s of the batched path against an fp32 matmul peak measured in this process.
2. Training throughput (samples/s) of the ego task and the joint task with the CPU profile, and
   the share of a training step spent waiting for data.
3. Data: synthetic world generation (default size), window cutting, KITTI conversion.
4. OpenCV DIS optical flow + ROI pooling at 1920 x 1200 (frames per second per preset).
Warm-up before timing, several repetitions, medians.
"""

from __future__ import annotations

import argparse
import itertools
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from nemo_lab.data.synthetic.config import WorldConfig
from nemo_lab.data.synthetic.generate import generate_world
from nemo_lab.data.windows import WindowSpec, cut_box_windows, cut_ego_windows
from nemo_lab.models.ego import EgoMotionNet
from nemo_lab.models.fol import FOLNet

SHARED_KITTI = Path(__file__).resolve().parents[4] / "shared" / "data" / "kitti_tracking"


def median_ms(fn: Callable[[], Any], repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1000)
    return statistics.median(times)


def nemo_models(hidden: int = 64, embed: int = 32, t_pred: int = 20) -> tuple[EgoMotionNet, FOLNet]:
    """Full NEMO (RNN-AE) at the CPU profile's sizes, in eval mode with MC dropout on."""
    ego = EgoMotionNet(2, t_pred, embed, hidden, gaussian=True, dropout=0.2, mc_dropout=True)
    box = FOLNet(
        (1920, 1200),
        t_pred,
        embed,
        hidden,
        gaussian=True,
        dropout=0.2,
        mc_dropout=True,
        flow_dim=50,
        ego_dim=2,
    )
    return ego.eval(), box.eval()


def _inputs(agents: int, t_obs: int = 10) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    corner = torch.rand(agents, 1, 2, generator=g) * 1500
    boxes = torch.cat([corner, corner + 50], -1).expand(agents, t_obs, 4).contiguous()
    return {
        "box_past": boxes,
        "flow_past": torch.randn(agents, t_obs, 50, generator=g),
        "ego_past": torch.randn(agents, t_obs, 2, generator=g),
    }


@torch.no_grad()
def forecast_batched(
    ego: EgoMotionNet, box: FOLNet, inputs: dict[str, torch.Tensor], k: int, sample: bool = True
) -> torch.Tensor:
    """All agents and modes in one call per stream: (B, K, T, 4) boxes."""
    prior = ego(inputs["ego_past"], k, sample=sample).values
    out = box(inputs["box_past"], inputs["flow_past"], prior, k, sample=sample)
    return box.forecast(out, inputs["box_past"], stochastic=True).values


@torch.no_grad()
def forecast_reference(
    ego: EgoMotionNet, box: FOLNet, inputs: dict[str, torch.Tensor], k: int, sample: bool = True
) -> torch.Tensor:
    """The straightforward way: a Python loop over agents and modes, batch size 1."""
    rows = []
    for a in range(inputs["box_past"].shape[0]):
        modes = []
        for _ in range(k):
            one = {key: value[a : a + 1] for key, value in inputs.items()}
            modes.append(forecast_batched(ego, box, one, 1, sample)[:, 0])
        rows.append(torch.stack(modes, 1))
    return torch.cat(rows)


def _gru_flops(inp: int, hidden: int) -> int:
    return 3 * (2 * inp * hidden + 2 * hidden * hidden) + 12 * hidden


def forecast_flops(
    agents: int, k: int, hidden: int = 64, embed: int = 32, t_obs: int = 10, t_pred: int = 20
) -> int:
    """Multiply-adds x 2 of the GRUs and linear layers of one batched NEMO forecast."""
    enc_ego = t_obs * (2 * 2 * embed + _gru_flops(embed, hidden))
    enc_box = t_obs * (2 * 8 * embed + _gru_flops(embed, hidden))
    enc_flow = t_obs * (2 * 50 * embed + _gru_flops(embed, hidden))
    dec_ego = t_pred * (2 * 2 * embed + _gru_flops(embed, hidden) + 2 * hidden * 5)
    h2 = 2 * hidden
    dec_box = t_pred * (2 * 4 * embed + 2 * 2 * embed + _gru_flops(2 * embed, h2) + 2 * h2 * 10)
    return agents * (enc_ego + enc_box + enc_flow) + agents * k * (dec_ego + dec_box)


def matmul_peak_gflops(n: int = 1024, repeats: int = 5) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    ms = median_ms(lambda: a @ b, repeats)
    return 2 * n**3 / (ms / 1000) / 1e9


def bench_inference(agent_counts: list[int], k: int, repeats: int) -> list[dict[str, Any]]:
    torch.manual_seed(0)
    ego, box = nemo_models()
    rows = []
    for agents in agent_counts:
        inputs = _inputs(agents)
        batched = median_ms(lambda i=inputs: forecast_batched(ego, box, i, k), repeats)
        reference = median_ms(
            lambda i=inputs: forecast_reference(ego, box, i, k), max(1, repeats // 3), warmup=1
        )
        flops = forecast_flops(agents, k)
        rows.append(
            {
                "agents": agents,
                "k": k,
                "batched_ms": round(batched, 2),
                "reference_ms": round(reference, 2),
                "speedup": round(reference / batched, 1),
                "batched_gflops": round(flops / (batched / 1000) / 1e9, 3),
                "forecast_mflop": round(flops / 1e6, 2),
            }
        )
    return rows


def bench_training(steps: int) -> list[dict[str, Any]]:
    """Samples/s of a training step at the CPU profile (batch 128, box stride 4), and the share
    of a step spent waiting for data, through the same data modules training uses."""
    from omegaconf import OmegaConf

    from nemo_lab.data.datamodule import WindowDataModule
    from nemo_lab.lit.box_task import BoxTask
    from nemo_lab.lit.ego_task import EgoTask
    from nemo_lab.run.schema import DataConfig

    results = []
    with tempfile.TemporaryDirectory() as cache:
        data = OmegaConf.structured(
            DataConfig(
                cache_dir=cache, batch_size=128, box_stride=4, synthetic=WorldConfig(videos=40)
            )
        )
        for name in ("ego", "joint"):
            torch.manual_seed(0)
            ego, box = nemo_models()
            ego.train()
            box.train()
            datamodule = WindowDataModule(data, "ego" if name == "ego" else "box", "imu")
            datamodule.setup()
            train = datamodule.sets["train"].tensors
            ego.norm.fit(torch.cat([train["ego_past"], train["ego_future"]], 1))
            if name == "ego":
                task = EgoTask(ego, k=10, dt=0.1, aleatoric=True, epistemic=True)
            else:
                box.fit_normalisation(train)
                task = BoxTask(
                    box,
                    ego,
                    k=10,
                    box_aleatoric=True,
                    box_epistemic=True,
                    ego_aleatoric=True,
                    ego_epistemic=True,
                )
            loader = datamodule.train_dataloader()
            results.append(_time_training(name, task, loader, steps))
    return results


def _time_training(name: str, task: Any, loader: Any, steps: int) -> dict[str, Any]:
    """Median time of ``steps`` training steps against that of only fetching their batches."""
    optimizer = task.configure_optimizers()["optimizer"]
    task.log = lambda *args, **kwargs: None  # outside a Trainer: nothing to log to

    def fetch_all():
        for i, _ in enumerate(loader):
            if i + 1 >= steps:
                break

    def train_all():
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


def bench_data(quick: bool) -> list[dict[str, Any]]:
    results = []
    cfg = WorldConfig(videos=40) if quick else WorldConfig()
    start = time.perf_counter()
    world = generate_world(cfg)
    results.append(
        {
            "what": f"synthetic world generation ({cfg.videos} videos)",
            "seconds": round(time.perf_counter() - start, 2),
            "tracks": sum(len(r.tracks) for r in world),
        }
    )
    spec = WindowSpec(10, 20, 1)
    start = time.perf_counter()
    ego = cut_ego_windows(world, range(len(world)), spec)
    box = cut_box_windows(world, range(len(world)), spec)
    results.append(
        {
            "what": "window cutting (stride 1)",
            "seconds": round(time.perf_counter() - start, 2),
            "ego_windows": len(ego),
            "box_windows": len(box),
        }
    )
    if SHARED_KITTI.is_dir():
        from nemo_lab.data.sources.kitti import main as kitti_main

        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            kitti_main(["--root", str(SHARED_KITTI), "--out", str(Path(tmp) / "kitti")])
            results.append(
                {
                    "what": "KITTI conversion (sequences 0000-0017)",
                    "seconds": round(time.perf_counter() - start, 2),
                }
            )
    return results


def bench_flow(repeats: int) -> list[dict[str, Any]]:
    """OpenCV dense flow + ROI pooling on rendered 1920 x 1200 frames: frames per second."""
    from nemo_lab.data.synthetic.generate import generate_with_scene
    from nemo_lab.data.synthetic.render import render_frames
    from nemo_lab.data.video import DenseFlow, FlowConfig

    _, scene = generate_with_scene(WorldConfig(videos=2, min_frames=40, max_frames=40))
    frames = list(itertools.islice(render_frames(scene, 0, 1.0), 4))
    boxes = torch.tensor([[800.0, 500.0, 1000.0, 650.0]] * 10).numpy()
    rows = []
    for preset in ("ultrafast", "fast", "medium"):
        for downscale in (1.0, 0.5):
            dense = DenseFlow(FlowConfig("dis", preset, downscale))

            def step(dense=dense):
                for a, b in itertools.pairwise(frames):
                    dense.pooled(a, b, boxes)

            ms = median_ms(step, repeats, warmup=1) / (len(frames) - 1)
            rows.append(
                {
                    "method": f"DIS {preset}",
                    "downscale": downscale,
                    "resolution": f"{frames[0].shape[1]}x{frames[0].shape[0]}",
                    "ms_per_frame": round(ms, 1),
                    "fps": round(1000 / ms, 1),
                }
            )
    return rows


def _table(rows: list[dict[str, Any]]) -> str:
    keys = list(rows[0])
    widths = {k: max(len(k), *(len(str(r[k])) for r in rows)) for k in keys}
    lines = ["  ".join(k.ljust(widths[k]) for k in keys)]
    lines += ["  ".join(str(r.get(k, "")).ljust(widths[k]) for k in keys) for r in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", help="write every figure to this JSON file")
    parser.add_argument("--quick", action="store_true", help="fewer repetitions, small world")
    args = parser.parse_args(argv)
    repeats = 3 if args.quick else 9
    report: dict[str, Any] = {
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "cpu": platform.processor() or platform.machine(),
        "python": platform.python_version(),
    }
    try:
        with open("/proc/cpuinfo") as handle:
            report["cpu"] = next(
                line.split(":", 1)[1].strip() for line in handle if line.startswith("model name")
            )
    except (OSError, StopIteration):
        pass
    report["matmul_peak_gflops"] = round(matmul_peak_gflops(), 2)
    report["inference"] = bench_inference([1, 32] if args.quick else [1, 32, 128], 10, repeats)
    for row in report["inference"]:
        row["share_of_matmul_peak"] = round(row["batched_gflops"] / report["matmul_peak_gflops"], 4)
    report["training"] = bench_training(10 if args.quick else 40)
    report["data"] = bench_data(args.quick)
    report["flow"] = bench_flow(1 if args.quick else 3)
    print(f"torch {report['torch']}, {report['threads']} threads, {report['cpu']}")
    print(f"fp32 matmul peak (1024^3): {report['matmul_peak_gflops']} GFLOP/s\n")
    print("Inference, full NEMO RNN-AE, K=10, MC dropout on (median ms):")
    print(_table(report["inference"]), "\n")
    print("Training step, CPU profile (hidden 64, batch 128):")
    print(_table(report["training"]), "\n")
    print("Optical flow + ROI pooling of 10 boxes, rendered synthetic frames:")
    print(_table(report["flow"]), "\n")
    print("Data:")
    for row in report["data"]:
        print("  " + ", ".join(f"{k}={v}" for k, v in row.items()))
    if args.json:
        from nemo_lab.core.files import atomic_write_json

        atomic_write_json(args.json, report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
