"""The paper's tables as data: every row (its experiment config, the paper's name, the paper's
numbers) in the paper's order, and the claims the paper makes about them. The Makefile's sweeps
and the report read the rows from here: ``python -m nemo_lab.report.paper 2`` prints Table II's
experiments.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

from nemo_lab.metrics.registry import MetricDef, metrics_of


@dataclass(frozen=True)
class Row:
    """A row of one of the paper's tables (or one we add). ``role``: ``reference`` (Const-Vel,
    what the ratios divide by), ``baseline`` (a fixed or fitted forecaster a user would try
    first), ``row`` (a learned row of the paper), ``ours`` (the paper's own, RNN-AE)."""

    experiment: str  # conf/experiment name
    label: str  # the paper's name for the row
    paper: tuple[float, ...] | None  # the paper's values in the order of the table's paper
    # metrics (metrics.registry); None for the rows we add
    role: str = "row"

    @property
    def task_name(self) -> str:
        """How a run folder names the row (the experiment's name, ``/`` as ``_``)."""
        return self.experiment.replace("/", "_")

    @property
    def baseline(self) -> bool:
        """A fixed or fitted baseline (one deterministic forecast), the reference included."""
        return self.role in ("reference", "baseline")


@dataclass(frozen=True)
class Table:
    """One of the paper's tables: its stream (whose metrics it shows) and its rows in the
    paper's order."""

    number: int
    stream: str
    rows: tuple[Row, ...]

    @property
    def metrics(self) -> list[MetricDef]:
        """The paper's columns (``paper=True`` in the metric registry)."""
        return metrics_of(self.stream, paper=True)

    @property
    def extras(self) -> list[MetricDef]:
        """Ours beyond the paper's columns: the model's own top mode (no oracle), independent
        minima, the uncertainty's quality."""
        return metrics_of(self.stream, paper=False)

    def role(self, role: str) -> Row:
        return next(row for row in self.rows if row.role == role)


TABLES = {
    1: Table(
        1,
        "ego",
        (
            Row("ego/const_vel", "Const-Vel", (0.3089, 0.8386), role="reference"),
            Row("ego/ridge", "Ridge (ours, not in the paper)", None, role="baseline"),
            Row("ego/rnn", "RNN", (0.1824, 0.4275)),
            Row("ego/rnn_e", "RNN-E", (0.1530, 0.3907)),
            Row("ego/rnn_a", "RNN-A", (0.1501, 0.3279)),
            Row("ego/rnn_ae", "RNN-AE (Ours)", (0.1324, 0.3031), role="ours"),
        ),
    ),
    2: Table(
        2,
        "box",
        (
            Row("const_vel", "Const-Vel (w/o scaling)", (92.27, 203.84, 0.2660), "reference"),
            Row("const_vel_scaled", "Const-Vel (w/ scaling)", (92.27, 203.84, 0.2999), "baseline"),
            Row("kalman", "Kalman CV (ours, not in the paper)", None, role="baseline"),
            Row("ridge", "Ridge (ours, not in the paper)", None, role="baseline"),
            Row("rnn_ae_ridge", "RNN-AE on the ridge ego forecast (ours, not in the paper)", None),
            Row("rnn_np", "RNN-NP", (70.97, 146.23, 0.2703)),
            Row("rnn_p_orb", "RNN-P (ORB)", (59.06, 123.81, 0.2985)),
            Row("rnn_p_imu", "RNN-P (IMU)", (54.81, 113.35, 0.3544)),
            Row("rnn_ap", "RNN-AP", (51.00, 107.2, 0.4009)),
            Row("rnn_ep", "RNN-EP", (51.81, 108.7, 0.4282)),
            Row("rnn_a", "RNN-A", (49.86, 105.3, 0.4652)),
            Row("rnn_e", "RNN-E", (49.91, 106.02, 0.4803)),
            Row("rnn_ae", "RNN-AE (Ours)", (49.02, 100.26, 0.5194), role="ours"),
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
    return [row.experiment for row in TABLES[table].rows]


def sweep_order(tables: list[int]) -> list[str]:
    """The tables' experiments in the order a sweep launches them (the report keeps the paper's
    order): learned rows first, each table's fullest row first (the paper lists them simplest
    first), Table I's before Table II's (whose rows load the ego stages Table I's train), then
    the baselines, a few seconds each, which fill the workers' last minutes. What the order
    buys is packing: the last long job no longer runs alone while the other worker idles."""
    learned = [row for t in tables for row in reversed(TABLES[t].rows) if not row.baseline]
    baselines = [row for t in tables for row in TABLES[t].rows if row.baseline]
    return [row.experiment for row in (*learned, *baselines)]


if __name__ == "__main__":
    print(",".join(sweep_order([int(t) for t in sys.argv[1:]])))
