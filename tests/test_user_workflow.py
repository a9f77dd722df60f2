"""What a Hydra + Lightning user does around a run: evaluate its checkpoint with another K or
split, read its logs, try the debug presets, optional loggers, Optuna with a failing trial, and
install the wheel into a fresh environment and run it from another directory."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest
import torch
import yaml

from nemo_lab.models.forecast import Forecast
from nemo_lab.run.checkpoint import load_task
from tests.cli import run_nemo_lab

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """A smoke rnn_ae run with the default loggers (CSV + TensorBoard)."""
    folder = tmp_path_factory.mktemp("trained") / "rnn_ae"
    proc = run_nemo_lab("+experiment=rnn_ae", "debug=smoke", f"hydra.run.dir={folder}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    return folder


def test_eval_reproduces_the_run_and_takes_another_k_and_split(trained, tmp_path):
    before = {p: p.stat().st_mtime_ns for p in trained.rglob("*") if p.is_file()}
    same = run_nemo_lab("eval", f"ckpt={trained}", f"hydra.run.dir={tmp_path / 'same'}")
    assert same.returncode == 0, same.stderr[-3000:]
    trained_metrics = json.loads((trained / "metrics.json").read_text())
    ran = trained_metrics["box"]
    again = json.loads((tmp_path / "same" / "metrics.json").read_text())
    for key in ("ade_px", "fde_px", "fiou", "ade_px_top1", "nll", "coverage_1sigma"):
        assert again["box"][key] == ran[key], key
    for key in ("ade_m", "ade_m_top1", "nll", "coverage_1sigma"):  # both streams of a Table II row
        assert again["ego"][key] == trained_metrics["ego"][key], key
    assert "on the test split" in same.stdout
    assert f"wrote {tmp_path / 'same' / 'metrics.json'}" in same.stdout
    other = run_nemo_lab(
        "eval", f"ckpt={trained}", "k=7", "split=val", f"hydra.run.dir={tmp_path / 'o'}"
    )
    assert other.returncode == 0, other.stderr[-3000:]
    payload = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert payload["evaluated"]["split"] == "val" and payload["k"] == 7
    assert payload["evaluated"]["ckpt"] == str(trained / "checkpoints" / "final.ckpt")
    assert payload["box"]["ade_px"] != ran["ade_px"]
    after = {p: p.stat().st_mtime_ns for p in trained.rglob("*") if p.is_file()}
    assert after == before  # evaluation never writes into the training run


def test_eval_changes_the_checkpoints_own_data_by_key_and_refuses_an_unknown_one(trained, tmp_path):
    other = run_nemo_lab(
        "eval", f"ckpt={trained}", "data.synthetic.seed=1", f"hydra.run.dir={tmp_path / 'w'}"
    )
    assert other.returncode == 0, other.stderr[-3000:]
    saved = yaml.safe_load((tmp_path / "w" / ".hydra" / "config.yaml").read_text())
    assert saved["data_changes"] == {"synthetic": {"seed": 1}}
    payload = json.loads((tmp_path / "w" / "metrics.json").read_text())
    assert payload["data"]["generator"]["seed"] == 1 and payload["data"]["videos"] == 12
    ran = json.loads((trained / "metrics.json").read_text())
    assert payload["box"]["ade_px"] != ran["box"]["ade_px"]  # another world, same small size
    bad = run_nemo_lab(
        "eval", f"ckpt={trained}", "data.synthetic.sead=1", f"hydra.run.dir={tmp_path / 'b'}"
    )
    assert bad.returncode == 1 and "error: config: data:" in bad.stderr and "sead" in bad.stderr


def test_eval_takes_the_mc_dropout_masks_and_draws_it_is_told_in_both_streams(trained, tmp_path):
    shared = run_nemo_lab("eval", f"ckpt={trained}", "masks=2", f"hydra.run.dir={tmp_path / 's'}")
    assert shared.returncode == 0, shared.stderr[-3000:]
    payload = json.loads((tmp_path / "s" / "metrics.json").read_text())
    ran = json.loads((trained / "metrics.json").read_text())
    assert payload["evaluated"]["masks"] == 2
    assert payload["box"]["ade_px"] != ran["box"]["ade_px"]
    assert payload["ego"]["ade_m"] != ran["ego"]["ade_m"]  # the row's ego stream shares them too
    refused = run_nemo_lab("eval", f"ckpt={trained}", "masks=0", f"hydra.run.dir={tmp_path / 'r'}")
    assert refused.returncode != 0 and "masks" in refused.stderr
    means = run_nemo_lab(
        "eval", f"ckpt={trained}", "draws=false", f"hydra.run.dir={tmp_path / 'd'}"
    )
    assert means.returncode == 0, means.stderr[-3000:]
    payload = json.loads((tmp_path / "d" / "metrics.json").read_text())
    assert payload["evaluated"]["draws"] is False
    assert payload["box"]["ade_px_eqk"] != ran["box"]["ade_px_eqk"]  # modes: masks only


def test_the_predictive_mean_as_mode_zero_is_the_k_modes_mean_and_eval_takes_it(trained, tmp_path):
    task, _ = load_task(trained / "checkpoints" / "final.ckpt")
    g = torch.Generator().manual_seed(0)
    means = torch.randn(3, 20, 5, 4, generator=g)
    forecast = Forecast(means + 1.0, means, None, modes_differ=True)
    assert task.predictive_first  # the per-mode sampler's default
    first = task.first_guess(forecast)
    torch.testing.assert_close(first.values[:, 0], means[:, : task.k].mean(1))
    torch.testing.assert_close(first.values[:, 1:], forecast.values[:, 1:])
    weights = torch.softmax(torch.randn(3, 20, generator=g), 1)
    weighted = task.first_guess(Forecast(means, means, None, True, weights))
    k = weights[:, : task.k] / weights[:, : task.k].sum(1, keepdim=True)
    torch.testing.assert_close(
        weighted.values[:, 0], (k[:, :, None, None] * means[:, : task.k]).sum(1)
    )
    task.predictive_first = False
    assert task.first_guess(forecast) is forecast
    out = tmp_path / "p"
    proc = run_nemo_lab("eval", f"ckpt={trained}", "predictive_first=false", f"hydra.run.dir={out}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    payload = json.loads((out / "metrics.json").read_text())
    ran = json.loads((trained / "metrics.json").read_text())
    assert payload["evaluated"]["predictive_first"] is False
    assert payload["box"]["ade_px_top1"] != ran["box"]["ade_px_top1"]


def _csv_columns(path: Path) -> set[str]:
    with path.open() as handle:
        return set(next(csv.reader(handle)))


def test_loggers_hold_test_metrics_hparams_learning_rate_and_stream_losses(trained):
    joint = trained / "csv" / "joint" / "attempt_1"
    columns = _csv_columns(joint / "metrics.csv")
    assert {"train/loss", "train/loss_box", "train/loss_ego", "val/ade_px"} <= columns
    assert any(c.startswith("lr-") for c in columns), columns
    hparams = yaml.safe_load((joint / "hparams.yaml").read_text())
    assert isinstance(hparams, dict) and hparams, "hparams.yaml is empty"
    test_columns = _csv_columns(trained / "csv" / "test_box" / "attempt_1" / "metrics.csv")
    assert {"test/ade_px", "test/fde_px", "test/fiou"} <= test_columns
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(trained / "tensorboard" / "test_box" / "attempt_1")).Reload()
    assert "test/ade_px" in events.Tags()["scalars"]
    value = events.Scalars("test/ade_px")[-1].value
    ran = json.loads((trained / "metrics.json").read_text())["box"]["ade_px"]
    assert value == pytest.approx(ran, rel=1e-5)


@pytest.mark.parametrize("preset", ["fdr", "overfit", "profiler"])
def test_debug_presets_run(preset, tmp_path):
    small = ["data.synthetic.videos=12", "ego.size.hidden_dim=16", "box.size.hidden_dim=16"]
    proc = run_nemo_lab(
        "+experiment=rnn_p_imu", f"debug={preset}", *small, f"hydra.run.dir={tmp_path}"
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["debug"] == preset
    if preset == "profiler":
        assert "Action" in proc.stdout + proc.stderr  # the profiler's summary table


def test_optional_loggers_compose_and_a_missing_package_is_named(tmp_path):
    for name, module in (("wandb", "wandb"), ("mlflow", "mlflow")):
        out = tmp_path / name
        proc = run_nemo_lab(
            "+experiment=const_vel", "debug=smoke", f"logger={name}", f"hydra.run.dir={out}"
        )
        try:
            __import__(module)
        except ImportError:
            assert proc.returncode == 1 and f"logger.{name}" in proc.stderr
            assert "not installed" in proc.stderr and not out.exists()
            continue
        assert proc.returncode == 0, proc.stderr[-3000:]  # offline: no account, no server
        assert (out / "metrics.json").is_file()


def test_optuna_records_a_failed_trial_and_goes_on(tmp_path):
    """A trial with ego.epochs=0 cannot run: it is recorded as failed (inf) and the search
    runs its other trials; the command still says that a job failed."""
    proc = run_nemo_lab(
        "-m",
        "hparams_search=optuna",
        "+experiment=rnn_p_imu",
        "debug=smoke",
        "hydra.sweeper.n_trials=4",
        "ego.epochs=choice(0,1)",
        f"hydra.sweep.dir={tmp_path}",
    )
    assert proc.returncode != 0 and "job(s) of the sweep" in proc.stderr
    failed = list(tmp_path.rglob("error.json"))
    finished = list(tmp_path.rglob("metrics.json"))
    assert failed and finished and len(failed) + len(finished) == 4
    best = yaml.safe_load((tmp_path / "optimization_results.yaml").read_text())
    assert best["best_params"]["ego.epochs"] == 1


def test_wheel_installs_into_a_fresh_environment_and_runs_from_elsewhere(tmp_path):
    """The configs travel inside the package: a non-editable install works from any folder."""
    wheels = tmp_path / "wheels"
    build = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-w",
            wheels,
            ROOT,
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert build.returncode == 0, build.stderr[-3000:]
    fresh = tmp_path / "fresh"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", fresh], check=True)
    site = Path(sysconfig.get_path("purelib", vars={"base": str(fresh), "platbase": str(fresh)}))
    install = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "--target",
            site,
            *wheels.glob("*.whl"),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert install.returncode == 0, install.stderr[-3000:]
    # The dependencies come from this environment; its editable nemo_lab does not (a path
    # entry in a .pth file adds the folder only, not the .pth files inside it).
    (site / "deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    python = str(fresh / "bin" / "python")
    where = subprocess.run(
        [python, "-c", "import nemo_lab; print(nemo_lab.__file__)"],
        capture_output=True,
        text=True,
        cwd=elsewhere,
    )
    assert where.stdout.startswith(str(site)), where.stdout + where.stderr
    env = {"NEMO_LAB_ROOT": str(elsewhere)}
    proc = run_nemo_lab(
        "+experiment=const_vel", "debug=smoke", cwd=elsewhere, env=env, python=python
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert list((elsewhere / "outputs" / "const_vel").glob("*/metrics.json"))


def test_the_min_error_curve_at_k_is_the_metric_at_k(trained):
    """One forecast of 20 modes gives both: its first K are scored, all 20 make the curve."""
    payload = json.loads((trained / "metrics.json").read_text())
    k = payload["k"]
    for stream, unit in (("ego", "m"), ("box", "px")):
        curve = payload["min_error_vs_k"][stream]
        digits = 5 if unit == "m" else 3
        assert curve["min_ade"][k - 1] == round(payload[stream][f"ade_{unit}"], digits), stream
        assert curve["min_fde"][k - 1] == round(payload[stream][f"min_fde_{unit}"], digits), stream
