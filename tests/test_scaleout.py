"""Scale-out: DDP on 2 CPU processes (gloo) gives the single-process metrics; the local
submitit launcher runs a sweep; joblib runs jobs in parallel."""

from __future__ import annotations

import json

import pytest

from nemo_lab.core.cpus import available_cpus
from nemo_lab.core.errors import ConfigError
from nemo_lab.data import datamodule, samplers
from nemo_lab.run import build
from tests.cli import run_nemo_lab
from tests.conftest import compose_config


def _same_but_draws(two: dict, one: dict) -> None:
    """Every number of ``one`` in ``two``, but the equal-K guesses (``*_eqk``): each process
    draws its own, so two processes give another Monte Carlo sample of them."""
    for key, value in one.items():
        if key.endswith("_eqk"):
            continue
        if key == "per_video":
            assert value.keys() == two[key].keys()
            for video, cells in value.items():
                _same_but_draws(two[key][video], cells)
        elif isinstance(value, float):
            assert two[key] == pytest.approx(value, rel=1e-12, abs=1e-12), key
        else:
            assert two[key] == value, key


def test_ddp_two_cpu_processes_match_single_process(tmp_path):
    """Through the ``nemo-lab`` command, training and eval. Lightning starts the second process
    from ``sys.argv``, which had lost its command word ("unknown command"); an eval worker had
    refused the folder its parent made and Lightning our batch sampler; and the per-video
    results and the reliability had been one process's share of the windows."""
    common = ["+experiment=const_vel_scaled", "debug=smoke", "logger=csv"]
    two_cpus = ["trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2"]
    single = run_nemo_lab(*common, f"hydra.run.dir={tmp_path / 'single'}")
    assert single.returncode == 0, single.stderr[-2000:]
    ddp = run_nemo_lab(
        "train", *common, *two_cpus, f"hydra.run.dir={tmp_path / 'ddp'}", console=True
    )
    assert ddp.returncode == 0, ddp.stderr[-3000:]
    for name, processes in (("eval_single", []), ("eval_ddp", two_cpus)):
        evaluated = run_nemo_lab(
            "eval",
            f"ckpt={tmp_path / 'single'}",
            *processes,
            f"hydra.run.dir={tmp_path / name}",
            console=True,
        )
        assert evaluated.returncode == 0, evaluated.stderr[-3000:]
    box = {
        f: json.loads((tmp_path / f / "metrics.json").read_text())["box"]
        for f in ("single", "ddp", "eval_single", "eval_ddp")
    }
    _same_but_draws(box["ddp"], box["single"])
    _same_but_draws(box["eval_ddp"], box["eval_single"])


def _windows(loader) -> list[int]:
    return [i for rows in loader.batch_sampler for i in rows]


def test_under_ddp_only_lightnings_loops_take_a_share_and_each_process_gets_one(monkeypatch):
    """Calibration, a pass outside Lightning's loops, had read this process's share of the
    validation split under DDP: each process fitted its own temperature (ego/rnn_a smoke: 0.2661
    on rank 0's half against 0.2985), and rank 0's went into ``final.ckpt``. And a split with
    fewer scenes than processes had given one process no batch: Lightning refused it in that
    process alone, and the other failed on a closed connection (two tracebacks)."""
    dm = build.data_module(compose_config("experiment=ego/rnn_a", "debug=smoke"), "ego")
    every = list(range(len(dm.sets["val"])))
    monkeypatch.setattr(samplers, "rank_and_world", lambda: (1, 2))
    assert _windows(dm.loader("val")) == every
    share = _windows(dm.val_dataloader())
    assert share and len(share) < len(every) and set(share) < set(every)
    scenes = len(samplers.scene_spans(len(every), dm.sets["val"].windows.scene))
    monkeypatch.setattr(datamodule, "rank_and_world", lambda: (0, scenes + 1))
    with pytest.raises(ConfigError, match=rf"{scenes + 1} processes, but the val split has"):
        dm.setup("fit")
    dm.setup("test")  # the test split alone: enough scenes for this many processes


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


@pytest.mark.parametrize(
    "settings",
    [
        ("hparams_search=optuna", "hydra.sweeper.n_trials=0"),  # Optuna's traceback
        ("hparams_search=optuna", "hydra.sweeper.n_jobs=0"),  # launched no job, forever
        ("hparams_search=optuna", "hydra.sweeper.direction=maximize"),  # the worst score
        ("hydra/launcher=joblib", "hydra.launcher.n_jobs=0"),  # joblib's traceback
        ("hydra/launcher=joblib", f"hydra.launcher.n_jobs={available_cpus() + 1}"),
        ("hydra/launcher=joblib", f"hydra.launcher.n_jobs=-{available_cpus() + 1}"),
        ("hydra/launcher=submitit_local", "hydra.launcher.timeout_min=0"),
    ],
    ids=lambda settings: settings[1],
)
def test_a_sweep_no_job_can_serve_is_refused_before_any(tmp_path, settings):
    group, setting = settings
    proc = run_nemo_lab(
        "-m",
        group,
        "+experiment=rnn_np",
        "debug=smoke",
        setting,
        f"hydra.sweep.dir={tmp_path / 'search'}",
        timeout=120,
    )
    key = setting.split("=")[0]
    assert proc.returncode == 1 and f"error: config: {key}:" in proc.stderr, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr and not (tmp_path / "search").exists()
