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

from dataclasses import dataclass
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
            job = _job(row_config(experiment, cache), step_ms, mode_ms, counts)
            total_s += job.seconds(trained) * seeds
            both_s += job.seconds(both_trained) * seeds
        rows.append({"sweep": f"table{table}", "seeds": seeds, "jobs": jobs, "s": total_s})
    rows.append({"sweep": "tables", "seeds": seeds, "jobs": jobs, "s": both_s})
    for row in rows:
        row["projected_wall_min"] = round(row.pop("s") / jobs / 60, 1)
    return rows


@dataclass(frozen=True)
class _Job:
    """One job's cost: its ego stage's training (``ego_key`` names the stage, None: no ego
    stream) and everything else (the box stage, the tests)."""

    ego_key: str | None
    ego_s: float
    rest_s: float

    def seconds(self, trained: set[str]) -> float:
        """The job's seconds in a sweep whose shared stages so far are ``trained`` (updated: an
        ego stage already there is loaded, not trained)."""
        if self.ego_key is None or self.ego_key in trained:
            return self.rest_s
        trained.add(self.ego_key)
        return self.ego_s + self.rest_s


def _job(
    cfg: Any, step_ms: dict[str, float], mode_ms: float, counts: dict[tuple, dict[str, int]]
) -> _Job:
    prior = build.has_prior(cfg)
    stochastic = _stochastic(cfg.box.net) or _stochastic(cfg.ego.net)
    modes = int(cfg.k) if stochastic else 1
    ego_key, ego_s, rest_s = None, 0.0, 0.0
    for stream in ("ego", "box"):
        if cfg[stream].stream != "rnn":
            continue
        key = (stream, str(cfg.ego.odometry.source))
        if key not in counts:
            dm = build.data_module(cfg, stream)
            counts[key] = {s: len(dm.sets[s]) for s in ("train", "val", "test")}
        n = counts[key]
        kind = "ego" if stream == "ego" else ("joint" if prior else "box")
        train = n["train"] / build.train_batch_size(cfg, stream) * step_ms[kind]
        validate = n["val"] * modes * mode_ms / build.validation_interval(cfg, stream)
        stage_s = build.stage_epochs(cfg, stream) * (train + validate) / 1000
        test = n["test"] * (modes + (20 if stochastic else 0)) + n["val"] * modes
        rest_s += test * mode_ms / 1000
        if stream == "ego":
            ego_key, ego_s = stage_key(plain(cfg), "ego"), stage_s
        else:
            rest_s += stage_s
    return _Job(ego_key, ego_s, rest_s)
