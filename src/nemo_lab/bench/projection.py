"""How long the table sweeps would take, projected from the per-step figures of this run.

A job's time is modelled from its stages: each epoch trains ``train windows / batch`` steps (the
measured step of that kind: ego, box alone, or joint) and forecasts every validation window
with its modes (K for rows with uncertainty, 1 otherwise) at the measured cost of one agent's
one mode; the test forecasts the test windows with those modes and with the 20 of the
min-error curve, after calibrating on validation. Const-Vel rows cost nothing; an ego stage
that an earlier row of the sweep trains is not trained again (``run.stage_cache``; ``make
tables``: Table I's rows train Table II's). Jobs run ``jobs`` at a time. Given the arithmetic
floors (each step at the matmul peak) instead of measured steps, it is the fastest these sweeps
can be on this machine. A model of the sweep, not a measurement of it: ``make table1`` / ``make
table2`` / ``make tables`` give the real wall time.
"""

from __future__ import annotations

from typing import Any

from nemo_lab.bench.rows import row_config
from nemo_lab.core.instantiate import plain
from nemo_lab.report.paper import experiments
from nemo_lab.run import build
from nemo_lab.run.stage_cache import stage_key


def _stochastic(net: Any) -> bool:
    return bool(net is not None and (net.get("gaussian") or net.get("mc_dropout")))


def project_sweeps(
    cache: str, step_ms: dict[str, float], mode_ms: float, seeds: int = 3, jobs: int = 2
) -> list[dict[str, Any]]:
    """``step_ms``: training step (ms) of kind ``ego``, ``box``, ``joint``; ``mode_ms``: the
    forecast of one agent's one mode (ms). One row per table run alone (``make table1``,
    ``make table2``) and one for both with Table I's ego stages shared (``make tables``)."""
    counts: dict[tuple, dict[str, int]] = {}
    both_s, both_trained = 0.0, set()
    rows = []
    for table in (1, 2):
        total_s, trained = 0.0, set()
        for experiment in experiments(table):
            cfg = row_config(experiment, cache)
            total_s += _job_s(cfg, step_ms, mode_ms, counts, trained) * seeds
            both_s += _job_s(cfg, step_ms, mode_ms, counts, both_trained) * seeds
        rows.append({"sweep": f"table{table}", "seeds": seeds, "jobs": jobs, "s": total_s})
    rows.append({"sweep": "tables", "seeds": seeds, "jobs": jobs, "s": both_s})
    for row in rows:
        row["projected_wall_min"] = round(row.pop("s") / jobs / 60, 1)
    return rows


def _job_s(
    cfg: Any,
    step_ms: dict[str, float],
    mode_ms: float,
    counts: dict[tuple, dict[str, int]],
    trained: set[str],
) -> float:
    """One job's seconds; an ego stage already in ``trained`` (the shared stages so far) is
    loaded, not trained, and a trained one is added."""
    prior = build.has_prior(cfg)
    stochastic = _stochastic(cfg.box.net) or _stochastic(cfg.ego.net)
    modes = int(cfg.k) if stochastic else 1
    seconds = 0.0
    for stream in ("ego", "box"):
        node = cfg[stream]
        if node.stream != "rnn":
            continue
        key = (stream, str(cfg.ego.odometry.source))
        if key not in counts:
            dm = build.data_module(cfg, stream)
            counts[key] = {s: len(dm.sets[s]) for s in ("train", "val", "test")}
        n = counts[key]
        kind = "ego" if stream == "ego" else ("joint" if prior else "box")
        shared = stage_key(plain(cfg), "ego") if stream == "ego" else None
        if shared not in trained:  # None (a box stage) never enters ``trained``
            train = n["train"] / build.train_batch_size(cfg, stream) * step_ms[kind]
            every = build.validation_interval(cfg, stream)
            validate = n["val"] * modes * mode_ms / every
            seconds += int(node.epochs) * (train + validate) / 1000
            trained.update({shared} - {None})
        test = n["test"] * (modes + (20 if stochastic else 0)) + n["val"] * modes
        seconds += test * mode_ms / 1000
    return seconds
