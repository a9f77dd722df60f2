"""The benchmark measures what training builds: its batched path gives the reference loop's
numbers, and the benchmark's figures come out."""

from __future__ import annotations

import subprocess
import sys

import torch

from nemo_lab.bench.inference import agents_batch, batched, bench_inference, reference
from nemo_lab.bench.rows import row_config, row_tasks


def test_batched_forecast_equals_the_reference_loop_in_deterministic_mode(tmp_path):
    cfg = row_config("rnn_p_imu", str(tmp_path), "debug=smoke")
    dm, task = row_tasks(cfg)["box"]
    task.eval()
    batch = agents_batch(dm, 5)
    fast = batched(task, batch, k=3)
    slow = reference(task, batch, k=3)
    assert fast.shape == (5, 1, 20, 4)  # deterministic row: one mode however many asked
    torch.testing.assert_close(fast, slow[:, :1], rtol=1e-5, atol=1e-4)


def test_inference_benchmark_reports_speedup_and_flops(tmp_path):
    cfg = row_config("rnn_ae", str(tmp_path), "debug=smoke")
    dm, task = row_tasks(cfg)["box"]
    rows = bench_inference(task, dm, [2], k=2, repeats=1)
    assert rows[0]["agents"] == 2 and rows[0]["speedup"] > 0 and rows[0]["forecast_mflop"] > 0


def test_module_entry_point_takes_the_dashed_spelling():
    from nemo_lab.cli.main import dashed_to_settings

    assert dashed_to_settings(["--json", "b.json", "--quick", "threads=2"]) == [
        "json=b.json",
        "quick=true",
        "threads=2",
    ]
    assert dashed_to_settings(["--json=my-b.json", "--help"]) == ["json=my-b.json", "--help"]
    ok = subprocess.run([sys.executable, "-m", "nemo_lab.bench", "--help"], capture_output=True)
    assert ok.returncode == 0 and b"quick" in ok.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "nemo_lab.bench", "--jsn", "x"], capture_output=True
    )
    assert bad.returncode == 2 and b"jsn" in bad.stderr


def test_the_report_file_replaces_only_an_earlier_report_and_is_refused_before_measuring(
    tmp_path, monkeypatch
):
    """``json=`` pointed at a checkpoint or an input by mistake was overwritten after the run."""
    import json

    import pytest

    from nemo_lab.bench import command
    from nemo_lab.core.errors import DataError

    monkeypatch.setattr(command, "measure", lambda quick, compiled: pytest.fail("measured"))
    data = tmp_path / "imu.csv"
    data.write_text("frame_id,speed_mps,yaw_rate_rps\n0,1.0,0.0\n")
    with pytest.raises(DataError, match=r"imu\.csv: json: an existing file that is no bench"):
        command.bench_command(str(data), quick=True, compile=False, threads=0)
    assert data.read_text().startswith("frame_id")
    earlier = tmp_path / "bench.json"
    earlier.write_text(json.dumps({"matmul_peak_gflops": 1.0}))
    with pytest.raises(pytest.fail.Exception, match="measured"):  # accepted: measuring starts
        command.bench_command(str(earlier), quick=True, compile=False, threads=0)


def test_training_benchmark_runs_every_stage_kind(tmp_path):
    from nemo_lab.bench.command import _training

    rows = _training(quick=False, compiled=False, cache=str(tmp_path), overrides=("debug=smoke",))
    # profile=kitti's box stage trains at batch 64 (its ego stage at data.batch_size, 32)
    shared, scenes = "joint, spreads from the means' head", "joint, batches of whole scenes"
    names = ["ego", "box", "joint", shared, scenes, "joint, batch 64", "joint"]
    assert [r["task"] for r in rows] == names
    assert 32 < rows[5]["batch"] <= 64  # the mean batch trained (an epoch's last is short)
    assert [r["bf16"] for r in rows] == [False] * 6 + [True]  # the joint step under autocast
    assert all(r["samples_per_s"] > 0 for r in rows)
    # The joint step's arithmetic holds the ego stream's and the box stream's, and the default's
    # spread MLPs are counted: the step without them does less
    assert rows[2]["step_mflop"] > max(rows[0]["step_mflop"], rows[1]["step_mflop"]) > 0
    assert 0 < rows[3]["step_mflop"] < rows[2]["step_mflop"]
    # Batches of whole scenes: fewer scenes than windows a batch, so fewer ego decodes a window
    assert rows[4]["scenes_per_batch"] < rows[4]["batch"]
    per_window = [r["step_mflop"] / r["batch"] for r in rows[2:5:2]]
    assert per_window[1] < per_window[0]


def test_forecast_arithmetic_counts_the_spread_mlp_of_every_decoded_mode(tmp_path):
    from nemo_lab.bench.inference import forecast_flops

    def task_with(hidden: int):
        spreads = [f"{s}.spread_hidden={hidden}" for s in ("ego", "box")]
        return row_tasks(row_config("rnn_ae", str(tmp_path), "debug=smoke", *spreads))["box"]

    (dm, own), (_, shared) = task_with(16), task_with(0)
    t_obs, agents, k = int(dm.cfg.t_obs), 3, 4
    extra = forecast_flops(own, agents, k, t_obs) - forecast_flops(shared, agents, k, t_obs)
    # MC dropout: every mode its own rollout in both streams, each step one MLP per stream
    per_mode = sum(
        net.t_pred * 2 * (net.decoder.cell.hidden_size * 16 + 16 * net.decoder.head.out_features)
        for net in own.nets().values()
    )
    assert extra == agents * k * per_mode
