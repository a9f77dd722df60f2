"""The report reads run folders only, keeps the paper's order, and marks failed/missing rows."""

from __future__ import annotations

import json

from nemo_lab.report.tables import TABLES, main


def _run(folder, task_name, seed, metrics=None):
    (folder / ".hydra").mkdir(parents=True)
    (folder / ".hydra" / "config.yaml").write_text(f"task_name: {task_name}\nseed: {seed}\n")
    if metrics is not None:
        payload = {
            "experiment": task_name,
            "seed": seed,
            "data": {"source": "synthetic"},
            "k": 10,
            **metrics,
        }
        (folder / "metrics.json").write_text(json.dumps(payload))


def box(ade: float, fde: float, fiou: float) -> dict:
    return {
        "box": {
            "ade_px": ade,
            "fde_px": fde,
            "fiou": fiou,
            "nll": None,
            "coverage_1sigma": None,
            "coverage_2sigma": None,
            "flow": True,
        }
    }


def test_report_tabulates_marks_failures_and_checks_claims(tmp_path):
    sweep = tmp_path / "multirun"
    n = 0
    for seed in (0, 1):
        _run(sweep / str(n), "const_vel", seed, box(40.0, 120.0, 0.30))
        _run(sweep / str(n + 1), "const_vel_scaled", seed, box(40.0, 120.0, 0.35))
        _run(sweep / str(n + 2), "rnn_p_imu", seed, box(30.0 + seed, 90.0, 0.40))
        _run(sweep / str(n + 3), "rnn_p_orb", seed, box(35.0, 95.0, 0.38))
        n += 4
    _run(sweep / str(n), "rnn_ae", 0)  # the deliberately failed run: no metrics.json
    out = tmp_path / "report"
    assert main([str(sweep), "--table", "2", "--out", str(out)]) == 0
    md = (out / "results.md").read_text()
    lines = (out / "results.csv").read_text().splitlines()
    assert len(lines) == 1 + len(TABLES[2][2])
    order = [line.split(",")[1] for line in lines[1:]]
    assert order == [row.experiment for row in TABLES[2][2]]
    rnn_ae = next(line for line in lines if line.split(",")[1] == "rnn_ae")
    assert ",0,FAILED," in rnn_ae
    assert "RNN-AE (Ours) **FAILED**" in md and "RNN-NP **MISSING**" in md
    assert "30.50 ± 0.71" in md  # mean +- std over the two seeds
    assert "the IMU prior is better than the ORB prior: **holds**" in md
    assert "linear box scaling improves Const-Vel's FIOU: **holds**" in md
    assert "no metrics.json" in md
