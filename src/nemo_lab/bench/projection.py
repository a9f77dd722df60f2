"""How long the table sweeps would take, projected from the per-step figures of this run.

A job's time is modelled from its stages: each epoch trains ``train windows / batch`` steps (the
measured step of that kind: ego, box alone, or joint) and forecasts every validation window
with its modes (K for rows with uncertainty, 1 otherwise) at the measured cost of one agent's
one mode; the test forecasts the test windows with those modes and with the 20 of the
min-error curve, after calibrating on validation. Const-Vel rows cost nothing; an ego stage
that an earlier row of the table trains is not trained again (``run.stage_cache``). Jobs run
``jobs`` at a time. A model of the sweep, not a measurement of it: ``make table1`` / ``make
table2`` give the real wall time.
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
    forecast of one agent's one mode (ms)."""
    counts: dict[tuple, dict[str, int]] = {}
    rows = []
    for table in (1, 2):
        total_s = 0.0
        trained: set[str] = set()  # the ego stages of this table so far
        for experiment in experiments(table):
            cfg = row_config(experiment, cache)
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
            total_s += seconds * seeds
        rows.append(
            {
                "table": table,
                "seeds": seeds,
                "jobs": jobs,
                "projected_wall_min": round(total_s / jobs / 60, 1),
            }
        )
    return rows
