"""docs/ARCHITECTURE.md's recipes followed as written: a new metric through the registry, a new
row as a user experiment (inheriting a row, changing a size) in a config folder of one's own."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from nemo_lab.metrics.classes import Scored, SummedMetric
from nemo_lab.metrics.registry import MetricDef, register_metric, unregister_metric
from nemo_lab.report.cli import report
from nemo_lab.run.train import run
from tests.cli import run_nemo_lab
from tests.conftest import compose_config


class FarFinal(SummedMetric):
    """The share of samples whose best-of-K final error is over a bound (a miss rate)."""

    VALUES = ("far_final",)

    def values(self, scored: Scored) -> dict[str, torch.Tensor]:
        final = (scored.paths[:, :, -1] - scored.target[:, None, -1]).norm(dim=-1).amin(1)
        return {"far_final": (final > 20.0).double()}


@pytest.fixture()
def far_final():
    """The recipe: a pure function (here inline), a Metric class, one line in the table."""
    metric = register_metric(
        MetricDef("far_final", "far final", "far_final", "far_final", length=False),
        group=lambda stream, groups, context: FarFinal(groups=groups),
    )
    yield metric
    unregister_metric(metric)


def test_a_new_metric_reaches_metrics_json_per_video_and_the_report(far_final, tmp_path):
    out = tmp_path / "runs" / "rnn_np"
    payload = run(compose_config("experiment=rnn_np", "debug=smoke", "logger=csv"), out)
    value = payload["box"]["far_final"]
    assert 0.0 <= value <= 1.0
    assert json.loads((out / "metrics.json").read_text())["box"]["far_final"] == value
    assert all("far_final" in v for v in payload["box"]["per_video"].values())
    report([str(tmp_path / "runs")], 2, str(tmp_path / "report"), allow_debug=True)
    assert "far final" in (tmp_path / "report" / "results.md").read_text()
    assert "ours far_final mean" in (tmp_path / "report" / "results.csv").read_text()


def test_a_user_experiment_in_its_own_config_folder_keeps_its_size_under_smoke(tmp_path):
    folder = tmp_path / "conf" / "experiment"
    folder.mkdir(parents=True)
    (folder / "rnn_ae_h32.yaml").write_text(
        "# @package _global_\n"
        "# RNN-AE with a box hidden size of 32: the row it inherits, and what differs.\n"
        "defaults:\n  - rnn_ae\n"
        "box:\n  size:\n    hidden_dim: 32\n"
    )
    run_dir = tmp_path / "run"
    proc = run_nemo_lab(
        "--config-dir",
        str(tmp_path / "conf"),
        "experiment=rnn_ae_h32",
        "debug=smoke",
        "logger=none",
        f"hydra.run.dir={run_dir}",
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    stored = torch.load(run_dir / "checkpoints" / "final.ckpt", weights_only=True)
    box = stored["hyper_parameters"]["box_net"]
    assert box["hidden_dim"] == 32 and box["gaussian"] and box["mc_dropout"]  # rnn_ae's, 32 wide
    assert stored["hyper_parameters"]["ego_net"]["hidden_dim"] == 16  # smoke's, not overridden
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["experiment"] == "rnn_ae_h32"
    assert "task_name: rnn_ae_h32" in (run_dir / ".hydra" / "config.yaml").read_text()


def test_a_size_set_on_the_net_is_refused_naming_the_one_key(tmp_path):
    from nemo_lab.core.errors import ConfigError

    cfg = compose_config("experiment=rnn_ae", "debug=smoke", "+box.net.hidden_dim=32")
    with pytest.raises(ConfigError, match=r"box\.net\.hidden_dim: .*box\.size\.hidden_dim"):
        run(cfg, tmp_path / "run")


def test_the_readme_lists_every_key_of_the_metric_registry():
    from nemo_lab.metrics.registry import METRICS, STREAMS

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    for metric in METRICS:
        for stream in metric.streams:
            assert f"`{metric.name(stream)}`" in readme or f"`{metric.key}`" in readme, (
                metric.key,
                STREAMS[stream].unit,
            )


def test_every_module_stays_small_enough_to_read():
    """A module has one job; the house rule is at most 350 lines (issue 26)."""
    package = Path(__file__).resolve().parents[1] / "src" / "nemo_lab"
    long = {
        str(path.relative_to(package)): n
        for path in package.rglob("*.py")
        if (n := len(path.read_text().splitlines())) > 350
    }
    assert not long, long
