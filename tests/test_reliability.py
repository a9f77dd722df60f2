"""Determinism, divergence guard, crash-and-resume, atomic writes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from nemo_lab.core.errors import TrainingDivergedError
from nemo_lab.core.files import atomic_write_json
from nemo_lab.run.train import run
from tests.conftest import compose_config

SMOKE = ("debug=smoke", "logger=csv")


def _numbers(payload: dict) -> dict:
    return {k: payload[k] for k in ("ego", "box", "min_error_vs_k") if k in payload}


def test_same_seed_same_numbers_other_seed_other_numbers(tmp_path):
    first = run(compose_config("+experiment=rnn_ae", *SMOKE), tmp_path / "a")
    again = run(compose_config("+experiment=rnn_ae", *SMOKE), tmp_path / "b")
    other = run(compose_config("+experiment=rnn_ae", *SMOKE, "seed=1"), tmp_path / "c")
    assert _numbers(first) == _numbers(again)
    assert first["box"]["ade_px"] != other["box"]["ade_px"]
    assert first["ego"]["ade_m"] != other["ego"]["ade_m"]


def test_diverging_loss_stops_the_run_naming_the_step(tmp_path):
    cfg = compose_config(
        "+experiment=ego/rnn",
        *SMOKE,
        "ego.optimizer.lr=1e30",
        "ego.epochs=3",
        "trainer.gradient_clip_val=null",
    )
    with pytest.raises(
        TrainingDivergedError, match=r"ego loss became (nan|inf) at epoch \d+, global step \d+"
    ):
        run(cfg, tmp_path)
    assert not (tmp_path / "metrics.json").exists()


def test_atomic_write_leaves_old_file_when_writing_fails(tmp_path):
    path = tmp_path / "metrics.json"
    atomic_write_json(path, {"ok": 1})

    class Unserialisable:
        pass

    with pytest.raises(TypeError):
        atomic_write_json(path, {"bad": Unserialisable()})
    assert json.loads(path.read_text()) == {"ok": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]


RESUME_ARGS = [
    "debug=smoke",
    "logger=csv",
    "data.synthetic.videos=30",
    "data.box_stride=1",
    "data.batch_size=16",
    "ego.epochs=3",
    "box.epochs=4",
]


def _cli(run_dir: Path, experiment: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "nemo_lab",
            f"+experiment={experiment}",
            *RESUME_ARGS,
            f"hydra.run.dir={run_dir}",
            *extra,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


def _killed_and_resumed(tmp_path: Path, experiment: str, stage: str, delay: float) -> dict:
    """Metrics of a run SIGKILLed ``delay`` s after ``stage``'s first checkpoint, resumed."""
    crashed = tmp_path / f"crashed-{stage}-{delay}"
    proc = _cli(crashed, experiment)
    first = crashed / "checkpoints" / stage / "last.ckpt"
    deadline = time.time() + 600
    while not first.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    time.sleep(delay)
    assert proc.poll() is None, "the run finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (crashed / "metrics.json").exists()
    resumed = _cli(crashed, experiment, "ckpt_path=last")
    assert resumed.wait(timeout=600) == 0, resumed.stderr.read()[-2000:]
    return json.loads((crashed / "metrics.json").read_text())


def _uninterrupted(tmp_path: Path, experiment: str) -> dict:
    whole = _cli(tmp_path / "whole", experiment)
    assert whole.wait(timeout=600) == 0, whole.stderr.read()[-2000:]
    return json.loads((tmp_path / "whole" / "metrics.json").read_text())


def test_a_run_with_dropout_killed_after_its_first_checkpoint_resumes_exactly(tmp_path):
    """Every random stream of a training step is derived from (seed, stage, epoch, batch):
    the epoch after a resume trains on the uninterrupted run's very numbers."""
    expected = _uninterrupted(tmp_path, "ego/rnn_e")
    got = _killed_and_resumed(tmp_path, "ego/rnn_e", "ego", 0.0)
    assert _numbers(got) == _numbers(expected)


@pytest.mark.slow
@pytest.mark.parametrize("experiment", ["rnn_ae", "rnn_e", "rnn_a", "rnn_p_imu"])
def test_sigkill_at_random_points_then_resume_gives_identical_metrics(tmp_path, experiment):
    """Killed in the ego stage, early and late in the joint stage: the same numbers."""
    import random

    expected = _uninterrupted(tmp_path, experiment)
    pick = random.Random(experiment)
    points = [("ego", 0.0), ("joint", pick.uniform(0.0, 0.3)), ("joint", pick.uniform(0.5, 1.5))]
    for stage, delay in points:
        got = _killed_and_resumed(tmp_path, experiment, stage, delay)
        assert _numbers(got) == _numbers(expected), (stage, delay)


@pytest.mark.slow
def test_compiled_decoders_give_the_eager_metrics_up_to_rounding(tmp_path):
    eager = run(compose_config("+experiment=rnn_ae", "debug=smoke", "logger=csv"), tmp_path / "e")
    compiled = run(
        compose_config("+experiment=rnn_ae", "debug=smoke", "logger=csv", "compile=true"),
        tmp_path / "c",
    )
    for stream in ("ego", "box"):
        for key, value in eager[stream].items():
            if isinstance(value, float):
                assert compiled[stream][key] == pytest.approx(value, rel=1e-4), (stream, key)


def test_training_losses_are_logged_on_the_steps_loggers_write(tmp_path):
    """Without a progress bar a step's losses are logged only where a logger writes them: the
    CSV logs equal those of a run that logs every step (progress bar on), and hold losses."""
    every = ("+experiment=rnn_a", *SMOKE, "trainer.log_every_n_steps=2", "box.epochs=2")
    quiet = run(compose_config(*every, "trainer.enable_progress_bar=false"), tmp_path / "a")
    shown = run(compose_config(*every, "trainer.enable_progress_bar=true"), tmp_path / "b")
    assert _numbers(quiet) == _numbers(shown)
    for stage in ("ego", "joint"):
        logs = [
            tmp_path / run_dir / "csv" / stage / "attempt_1" / "metrics.csv" for run_dir in "ab"
        ]
        text = logs[0].read_text()
        assert text == logs[1].read_text()
        rows = [line for line in text.splitlines()[1:] if line.split(",")[0] != ""]
        header = text.splitlines()[0].split(",")
        losses = [r for r in rows if r.split(",")[header.index("train/loss")] != ""]
        assert len(losses) >= 2, text
