"""Scale-out: DDP on 2 CPU processes (gloo) gives the single-process metrics; the local
submitit launcher runs a sweep; joblib runs jobs in parallel."""

from __future__ import annotations

import json

import pytest

from tests.cli import run_nemo_lab


def test_ddp_two_cpu_processes_match_single_process(tmp_path):
    common = ["+experiment=const_vel_scaled", "debug=smoke", "logger=csv"]
    single = run_nemo_lab(*common, f"hydra.run.dir={tmp_path / 'single'}")
    assert single.returncode == 0, single.stderr[-2000:]
    ddp = run_nemo_lab(
        *common,
        "trainer=ddp",
        "trainer.accelerator=cpu",
        "trainer.devices=2",
        f"hydra.run.dir={tmp_path / 'ddp'}",
    )
    assert ddp.returncode == 0, ddp.stderr[-3000:]
    one = json.loads((tmp_path / "single" / "metrics.json").read_text())["box"]
    two = json.loads((tmp_path / "ddp" / "metrics.json").read_text())["box"]
    for key in ("ade_px", "fde_px", "fiou"):
        assert two[key] == pytest.approx(one[key], rel=1e-12, abs=1e-12), key


@pytest.mark.parametrize("launcher", ["joblib", "submitit_local"])
def test_sweep_launchers_run_every_job(tmp_path, launcher):
    extra = (
        ["hydra.launcher.n_jobs=2"] if launcher == "joblib" else ["hydra.launcher.timeout_min=10"]
    )
    proc = run_nemo_lab(
        "-m",
        "+experiment=const_vel,ego/const_vel",
        "debug=smoke",
        "seed=0,1",
        f"hydra/launcher={launcher}",
        *extra,
        f"hydra.sweep.dir={tmp_path}",
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    found = sorted(p.parent.name for p in tmp_path.rglob("metrics.json"))
    assert len(found) == 4, found


def test_optuna_search_runs_trials_and_reports_the_best(tmp_path):
    proc = run_nemo_lab(
        "-m",
        "hparams_search=optuna",
        "+experiment=rnn_np",
        "debug=smoke",
        "hydra.sweeper.n_trials=2",
        f"hydra.sweep.dir={tmp_path}",
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    best = (tmp_path / "optimization_results.yaml").read_text()
    assert "best_params" in best and "box.size.hidden_dim" in best
