"""The paper's tables as data: every row (its experiment config, the paper's name, the paper's
numbers) in the paper's order, and the claims the paper makes about them. The Makefile's sweeps
and the report read the rows from here: ``python -m nemo_lab.report.paper 2`` prints Table II's
experiments.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass


@dataclass(frozen=True)
class Row:
    experiment: str  # conf/experiment name
    task_name: str  # what the experiment sets as task_name (how a run folder names its row)
    label: str  # the paper's name for the row
    paper: tuple[float, ...] | None  # the paper's values in the table's metric order; None for
    # the baselines we add (not in the paper)
    baseline: bool = False  # a fixed or fitted baseline (one deterministic forecast)


TABLE1_METRICS = (("ade_m", "ADE (m)", False), ("fde_m", "FDE (m)", False))
TABLE2_METRICS = (
    ("ade_px", "ADE (px)", False),
    ("fde_px", "FDE (px)", False),
    ("fiou", "FIOU", True),
)
# Ours beyond the paper's columns: the model's own top mode (no oracle), independent minima,
# and the uncertainty's quality (NLL, coverage of the 1- and 2-sigma ellipses: ideal 0.393 /
# 0.865). (key, label, higher is better or None when neither).
_UNCERTAINTY_METRICS = (
    ("nll", "NLL", False),
    ("coverage_1sigma", "cov 1σ", None),
    ("coverage_2sigma", "cov 2σ", None),
)
EXTRA_METRICS = {
    1: (
        ("ade_m_top1", "ADE top-1 (m)", False),
        ("fde_m_top1", "FDE top-1 (m)", False),
        ("min_fde_m", "minFDE (m)", False),
        *_UNCERTAINTY_METRICS,
    ),
    2: (
        ("ade_px_top1", "ADE top-1 (px)", False),
        ("fde_px_top1", "FDE top-1 (px)", False),
        ("fiou_top1", "FIOU top-1", True),
        ("min_fde_px", "minFDE (px)", False),
        ("max_fiou", "max FIOU", True),
        *_UNCERTAINTY_METRICS,
    ),
}
TABLES = {
    1: (
        "ego",
        TABLE1_METRICS,
        (
            Row("ego/const_vel", "ego_const_vel", "Const-Vel", (0.3089, 0.8386), baseline=True),
            Row("ego/ridge", "ego_ridge", "Ridge (ours, not in the paper)", None, baseline=True),
            Row("ego/rnn", "ego_rnn", "RNN", (0.1824, 0.4275)),
            Row("ego/rnn_e", "ego_rnn_e", "RNN-E", (0.1530, 0.3907)),
            Row("ego/rnn_a", "ego_rnn_a", "RNN-A", (0.1501, 0.3279)),
            Row("ego/rnn_ae", "ego_rnn_ae", "RNN-AE (Ours)", (0.1324, 0.3031)),
        ),
    ),
    2: (
        "box",
        TABLE2_METRICS,
        (
            Row(
                "const_vel",
                "const_vel",
                "Const-Vel (w/o scaling)",
                (92.27, 203.84, 0.2660),
                baseline=True,
            ),
            Row(
                "const_vel_scaled",
                "const_vel_scaled",
                "Const-Vel (w/ scaling)",
                (92.27, 203.84, 0.2999),
                baseline=True,
            ),
            Row("kalman", "kalman", "Kalman CV (ours, not in the paper)", None, baseline=True),
            Row("ridge", "ridge", "Ridge (ours, not in the paper)", None, baseline=True),
            Row("rnn_np", "rnn_np", "RNN-NP", (70.97, 146.23, 0.2703)),
            Row("rnn_p_orb", "rnn_p_orb", "RNN-P (ORB)", (59.06, 123.81, 0.2985)),
            Row("rnn_p_imu", "rnn_p_imu", "RNN-P (IMU)", (54.81, 113.35, 0.3544)),
            Row("rnn_ap", "rnn_ap", "RNN-AP", (51.00, 107.2, 0.4009)),
            Row("rnn_ep", "rnn_ep", "RNN-EP", (51.81, 108.7, 0.4282)),
            Row("rnn_a", "rnn_a", "RNN-A", (49.86, 105.3, 0.4652)),
            Row("rnn_e", "rnn_e", "RNN-E", (49.91, 106.02, 0.4803)),
            Row("rnn_ae", "rnn_ae", "RNN-AE (Ours)", (49.02, 100.26, 0.5194)),
        ),
    ),
}
# The paper's claims, as (better row, worse row, what the paper says).
CLAIMS = {
    1: (
        ("ego/rnn", "ego/const_vel", "RNN improves on Const-Vel"),
        (
            "ego/rnn_e",
            "ego/rnn",
            "epistemic uncertainty improves on its counterpart (RNN-E vs RNN)",
        ),
        (
            "ego/rnn_a",
            "ego/rnn",
            "aleatoric uncertainty improves on its counterpart (RNN-A vs RNN)",
        ),
        ("ego/rnn_ae", "ego/rnn_e", "RNN-AE improves on RNN-E"),
        ("ego/rnn_ae", "ego/rnn_a", "RNN-AE improves on RNN-A"),
    ),
    2: (
        ("const_vel_scaled", "const_vel", "linear box scaling improves Const-Vel's FIOU", "fiou"),
        ("rnn_np", "const_vel", "RNN-NP improves ADE and FDE on Const-Vel", ("ade_px", "fde_px")),
        ("rnn_p_imu", "rnn_np", "an ego prior is better than none (RNN-P (IMU) vs RNN-NP)"),
        ("rnn_p_imu", "rnn_p_orb", "the IMU prior is better than the ORB prior"),
        (
            "rnn_ap",
            "rnn_p_imu",
            "an aleatoric ego prior improves on the deterministic one (RNN-AP)",
        ),
        (
            "rnn_ep",
            "rnn_p_imu",
            "an epistemic ego prior improves on the deterministic one (RNN-EP)",
        ),
        ("rnn_a", "rnn_ap", "aleatoric uncertainty in both streams improves on RNN-AP"),
        ("rnn_e", "rnn_ep", "epistemic uncertainty in both streams improves on RNN-EP"),
    ),
}


def experiments(table: int) -> list[str]:
    """The experiment configs of a table's rows, in the paper's order."""
    return [row.experiment for row in TABLES[table][2]]


def sweep_order(tables: list[int]) -> list[str]:
    """The tables' experiments in the order a sweep launches them (the report keeps the paper's
    order): learned rows first, each table's fullest row first (the paper lists them simplest
    first), Table I's before Table II's (whose rows load the ego stages Table I's train), then
    the baselines, a few seconds each, which fill the workers' last minutes. What the order
    buys is packing: the last long job no longer runs alone while the other worker idles."""
    learned = [row for t in tables for row in reversed(TABLES[t][2]) if not row.baseline]
    baselines = [row for t in tables for row in TABLES[t][2] if row.baseline]
    return [row.experiment for row in (*learned, *baselines)]


if __name__ == "__main__":
    print(",".join(sweep_order([int(t) for t in sys.argv[1:]])))
