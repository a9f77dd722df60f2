"""Every experiment config (every row of Tables I and II) runs end to end with debug=smoke."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import pytest
from omegaconf import OmegaConf

from nemo_lab.core.runfolder import CONFIG_DIR
from nemo_lab.report.cli import report
from nemo_lab.report.paper import TABLES, sweep_order
from nemo_lab.run.train import run
from tests.cli import run_nemo_lab
from tests.conftest import compose_config

EXPERIMENTS = sorted(
    str(p.relative_to(CONFIG_DIR / "experiment").with_suffix(""))
    for p in (CONFIG_DIR / "experiment").rglob("*.yaml")
)
TABLE_ROWS = [row.experiment for number in (1, 2) for row in TABLES[number].rows]


def test_every_table_row_has_an_experiment():
    assert sorted(TABLE_ROWS) == EXPERIMENTS


def test_a_sweep_launches_every_row_once_learned_rows_first_table_one_first():
    order = sweep_order([1, 2])
    assert sorted(order) == sorted(TABLE_ROWS)
    baseline = {row.experiment for n in (1, 2) for row in TABLES[n].rows if row.baseline}
    first_baseline = min(order.index(name) for name in baseline)
    assert set(order[first_baseline:]) == baseline
    assert set(order[:first_baseline]).isdisjoint(baseline)
    table1 = {row.experiment for row in TABLES[1].rows}
    assert all(name in table1 for name in order[:4]) and order[0] == "ego/rnn_ae"
    assert sweep_order([2])[0] == "rnn_ae" and sweep_order([2])[-1] == "ridge"


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_experiment_runs_with_smoke_profile(experiment, tmp_path):
    cfg = compose_config(f"+experiment={experiment}", "debug=smoke", "logger=csv")
    payload = run(cfg, tmp_path, experiment=experiment)
    written = json.loads((tmp_path / "metrics.json").read_text())
    assert written == json.loads(json.dumps(payload))
    has_ego = cfg.ego.stream != "none"
    has_box = cfg.box.stream != "none"
    assert ("ego" in written) == has_ego and ("box" in written) == has_box
    if has_box:
        box = written["box"]
        assert all(math.isfinite(box[k]) for k in ("ade_px", "fde_px", "fiou"))
        # every row has a distribution (a point row: its errors' Gaussian) and K guesses
        assert math.isfinite(box["nll"]) and math.isfinite(box["ade_px_eqk"])
        assert box["ade_px_eqk"] <= box["ade_px"] + 1e-9 and box["temperature"]["centre"] > 0
    if has_ego and cfg.ego.odometry.source == "imu":
        assert math.isfinite(written["ego"]["ade_m"])
    if cfg.ego.stream == "rnn" or cfg.box.stream == "rnn":
        assert list(tmp_path.glob("checkpoints/*/last.ckpt"))
        assert list(tmp_path.glob("csv/*/attempt_1/metrics.csv"))


def test_cli_entry_point_writes_metrics_and_prints_table(tmp_path):
    out = tmp_path / "run"
    proc = run_nemo_lab("+experiment=rnn_ae", "debug=smoke", f"hydra.run.dir={out}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["experiment"] == "rnn_ae" and set(metrics) >= {
        "ego",
        "box",
        "git_rev",
        "runtime_s",
    }
    assert "ade_px=" in proc.stdout and "ade_m=" in proc.stdout
    assert (out / ".hydra" / "config.yaml").is_file()
    assert list((out / "tensorboard").rglob("events.out.tfevents.*"))


def test_multirun_survives_a_failing_job_and_the_report_marks_it(tmp_path):
    """rnn_p_orb with ego.epochs=0 cannot train (the two Const-Vel rows do not train): that job
    fails, the other two still finish, the command exits non-zero, the report marks the row.
    No ``hydra.sweep.dir`` is given: the rows (three task names) share the one sweep folder."""
    rows = "+experiment=const_vel,rnn_p_orb,ego/const_vel"
    proc = subprocess.run(
        [sys.executable, "-m", "nemo_lab", "-m", rows, "ego.epochs=0", "debug=smoke"],
        capture_output=True,
        text=True,
        timeout=900,
        env={**os.environ, "NEMO_LAB_ROOT": str(tmp_path)},
    )
    assert proc.returncode != 0
    assert "1 job(s) of the sweep" in proc.stderr
    (sweep,) = (tmp_path / "multirun").iterdir()
    assert sorted(p.name for p in sweep.iterdir() if p.is_dir()) == ["0", "1", "2"]
    assert (sweep / "0" / "metrics.json").is_file() and (sweep / "2" / "metrics.json").is_file()
    assert "ego.epochs: 0" in json.loads((sweep / "1" / "error.json").read_text())["error"]
    report([str(sweep)], 2, str(tmp_path / "report"), allow_debug=True)
    md = (tmp_path / "report" / "results.md").read_text()
    assert "RNN-P (ORB) **FAILED**" in md and "ego.epochs: 0" in md


def test_smoke_sweep_of_every_experiment_then_the_report(tmp_path):
    """One Hydra multirun over every experiment config, as `make table1/table2` run them."""
    sweep = tmp_path / "sweep"
    proc = run_nemo_lab(
        "-m",
        f"+experiment={','.join(EXPERIMENTS)}",
        "debug=smoke",
        "logger=csv",
        f"hydra.sweep.dir={sweep}",
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert len(list(sweep.rglob("metrics.json"))) == len(EXPERIMENTS)
    report([str(sweep)], None, str(tmp_path / "report"), allow_debug=True)
    for table in (1, 2):
        md = (tmp_path / "report" / f"results_table{table}.md").read_text()
        assert "FAILED" not in md and "MISSING" not in md
    # a box stream's `flow` says what it read (a baseline reads none, where the data has it):
    # baselines had recorded true in training and false in `eval`; the data line is the data's
    for metrics_file in sweep.rglob("metrics.json"):
        payload = json.loads(metrics_file.read_text())
        config = OmegaConf.load(metrics_file.parent / ".hydra" / "config.yaml")
        assert payload["data"]["has_flow"] is True
        if payload.get("box") is not None:
            assert payload["box"]["flow"] is (config.box.stream == "rnn"), metrics_file
    data_lines = [line for line in md.splitlines() if line.startswith("- data: ")]
    assert len(data_lines) == 1 and data_lines[0].endswith(", flow")
