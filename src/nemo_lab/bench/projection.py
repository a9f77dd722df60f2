"""How long the table sweeps would take, projected from the per-step figures of this run.

A job's time is modelled from its stages: each epoch trains its training windows (the measured
step of that kind: ego, box alone, or joint, at the batch the row trains with) and every
``validate_every``-th forecasts the validation windows with its modes (K where its task's
modes differ, 1 otherwise); then calibration forecasts the validation windows (a row without
modes of its own also the training windows) and the test the test windows with max(K, 20)
modes (the min-error curve's), 1 for a point row. Const-Vel and other fitted rows cost nothing;
an ego stage that an earlier job of the sweep trains is not trained again
(``run.stage_cache``; ``make tables``: Table I's rows train Table II's).

Two price lists (``Prices``): the measured ones (a step of each kind, one agent's one mode of
each stream) and the floor, where every step and forecast is its own row's arithmetic at the
matmul peak, the ego stream of a box row decoded once per scene of each batch (as the joint
stage and evaluation decode it; in a training epoch of shuffled windows, the scenes a batch is
expected to hold). Jobs run ``jobs`` at a time with no idle worker. Under early stopping a stage
trains between its earliest possible stop (``build.earliest_epochs``) and all its epochs, so a
sweep with it (``make table-kitti``) is projected at both; at the floor and the earliest stops
it is the least time any float32 kernel could take on this machine for this algorithm (to the
expectation of a shuffled batch's scenes). A model of the sweep, not a measurement of it: the
make targets give the real wall time.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import torch
from omegaconf import DictConfig

from nemo_lab.bench.inference import forecast_flops
from nemo_lab.bench.rows import row_config
from nemo_lab.bench.training import BACKWARD_FACTOR
from nemo_lab.core.instantiate import plain
from nemo_lab.data.splits import SPLITS
from nemo_lab.report.paper import experiments
from nemo_lab.run import build
from nemo_lab.run.stage_cache import stage_key

KITTI = ("data=kitti", "profile=kitti")  # what `make table-kitti` adds to every row


@dataclass(frozen=True)
class Prices:
    """Measured: ``step_ms`` a training step of each kind (``ego``, ``box``, ``joint``) and
    ``mode_ms`` one agent's one forecast mode of each stream (``ego``, ``box``). With
    ``peak_gflops``: every step and forecast at its own arithmetic at that peak instead."""

    step_ms: dict[str, float] = field(default_factory=dict)
    mode_ms: dict[str, float] = field(default_factory=dict)
    peak_gflops: float | None = None


@dataclass(frozen=True)
class _Stage:
    """One stream's stage of a job: its task (for the arithmetic), the windows of each split
    and its ego decodes, and how it trains and is tested."""

    stream: str
    kind: str
    task: Any
    t_obs: int
    windows: dict[str, int]
    ego_decodes: dict[str, int | None]  # a box row's ego stream's, in each split's pass
    batch: int
    every: int
    epochs: tuple[int, int]  # (earliest stop, all)
    modes: int  # decoded at validation and calibration: K where the task's modes differ, else 1

    def forecast_ms(self, prices: Prices, split: str, modes: int) -> float:
        """Every window of ``split`` forecast with ``modes`` modes."""
        n = self.windows[split]
        if prices.peak_gflops is None:
            return n * modes * prices.mode_ms[self.stream]
        flops = forecast_flops(self.task, n, modes, self.t_obs, scenes=self.ego_decodes[split])
        return flops / prices.peak_gflops / 1e6

    def epoch_ms(self, prices: Prices) -> float:
        """One epoch's training steps."""
        n = self.windows["train"]
        if prices.peak_gflops is None:
            return n / self.batch * prices.step_ms[self.kind]
        decodes = self.ego_decodes["train"]
        flops = BACKWARD_FACTOR * forecast_flops(self.task, n, 1, self.t_obs, scenes=decodes)
        return flops / prices.peak_gflops / 1e6

    def seconds(self, prices: Prices, earliest: bool) -> tuple[float, float]:
        """(training with its validations, calibration and test) of the stage."""
        epochs = self.epochs[0 if earliest else 1]
        validate = self.forecast_ms(prices, "val", self.modes)
        train = epochs * self.epoch_ms(prices) + epochs // self.every * validate
        point = self.modes == 1  # one mode decoded (its guesses are draws of its residuals)
        test = validate + self.forecast_ms(
            prices, "test", 1 if point else build.eval_modes(self.modes)
        )
        if point:  # ... which are fitted on the training split
            test += self.forecast_ms(prices, "train", 1)
        return train / 1000, test / 1000


@dataclass(frozen=True)
class _Job:
    """One job: its stages, and the key of its ego stage (None: no ego stage to train)."""

    stages: tuple[_Stage, ...]
    ego_key: str | None

    def seconds(self, prices: Prices, trained: set[str], earliest: bool = False) -> float:
        """The job's seconds in a sweep whose shared stages so far are ``trained`` (updated: an
        ego stage already there is loaded, not trained)."""
        total = 0.0
        for stage in self.stages:
            train, test = stage.seconds(prices, earliest)
            shared = stage.stream == "ego" and self.ego_key in trained
            total += test + (0.0 if shared else train)
        if self.ego_key is not None:
            trained.add(self.ego_key)
        return total


class _Jobs:
    """Jobs built from row configs, each data module and task built once."""

    def __init__(self) -> None:
        self.data: dict[str, Any] = {}
        self.tasks: dict[str, Any] = {}

    def job(self, cfg: DictConfig) -> _Job:
        stages, ego_key = [], None
        for stream in ("ego", "box"):
            if cfg[stream].stream != "rnn":
                continue
            dm = self._data(cfg, stream)
            task = self._task(cfg, stream, dm)
            kind = "ego" if stream == "ego" else ("joint" if build.has_prior(cfg) else "box")
            batch = build.train_batch_size(cfg, stream)
            stages.append(
                _Stage(
                    stream=stream,
                    kind=kind,
                    task=task,
                    t_obs=int(dm.cfg.t_obs),
                    windows={s: len(dm.sets[s]) for s in SPLITS},
                    ego_decodes=_ego_decodes(dm, batch, str(cfg.data.train_batches)),
                    batch=batch,
                    every=build.validation_interval(cfg, stream),
                    epochs=(build.earliest_epochs(cfg, stream), build.stage_epochs(cfg, stream)),
                    modes=int(cfg.k) if task.modes_differ else 1,
                )
            )
            if stream == "ego":
                ego_key = stage_key(plain(cfg), "ego")
        return _Job(tuple(stages), ego_key)

    def _data(self, cfg: DictConfig, stream: str) -> Any:
        key = repr((stream, plain(cfg.data), plain(cfg.ego.odometry)))
        if key not in self.data:
            self.data[key] = build.data_module(cfg, stream)
        return self.data[key]

    def _task(self, cfg: DictConfig, stream: str, dm: Any) -> Any:
        key = repr((stream, plain(cfg.data), plain(cfg.ego), plain(cfg.box)))
        if key not in self.tasks:
            self.tasks[key] = build.task(cfg, stream, dm, build.meta(cfg, dm.data, None, "bench"))
        return self.tasks[key]


def _ego_decodes(dm: Any, batch: int, train_batches: str) -> dict[str, int | None]:
    """How often a box row's ego stream is decoded in each split (None: windows without scene
    ids, each its own): once per scene of each batch. An evaluation reads a scene's windows
    together; a training epoch of whole-scene batches (``scenes``) decodes each scene once, one
    of independently shuffled windows the scenes expected in each batch of ``batch`` windows
    (a scene of s of the N windows is in a given batch unless all b miss it:
    C(N - s, b) / C(N, b))."""
    decodes: dict[str, int | None] = {}
    for split in SPLITS:
        scene = dm.sets[split].windows.scene
        if scene is None:
            decodes[split] = None
            continue
        sizes = torch.unique(scene, return_counts=True)[1].tolist()
        n = len(scene)
        if split != "train" or train_batches == "scenes" or batch >= n:
            decodes[split] = len(sizes)
            continue
        missed = [math.exp(_log_choose(n - s, batch) - _log_choose(n, batch)) for s in sizes]
        decodes[split] = round(n / batch * sum(1 - m for m in missed))
    return decodes


def _log_choose(n: int, k: int) -> float:
    """log C(n, k); -inf where k > n (no way to choose)."""
    if k > n:
        return -math.inf
    return math.lgamma(n + 1) - math.lgamma(k + 1) - math.lgamma(n - k + 1)


def _minutes(seconds: float, jobs: int) -> float:
    return round(seconds / jobs / 60, 1)


def project_sweeps(
    cache: str, prices: list[Prices], seeds: int, jobs: int = 2
) -> list[list[dict[str, Any]]]:
    """``make table1``, ``make table2`` and ``make tables`` (both, Table I's ego stages shared)
    on the synthetic world, under each of ``prices``: one list of rows per price list."""
    built, rows = _Jobs(), []
    tables = {t: [built.job(row_config(e, cache)) for e in experiments(t)] for t in (1, 2)}
    for price in prices:
        both_s, both_trained, out = 0.0, set(), []
        for table, table_jobs in tables.items():
            total_s, trained = 0.0, set()
            for job in table_jobs:
                total_s += job.seconds(price, trained) * seeds
                both_s += job.seconds(price, both_trained) * seeds
            out.append({"sweep": f"table{table}", "seeds": seeds, "seconds": total_s})
        out.append({"sweep": "tables", "seeds": seeds, "seconds": both_s})
        rows.append(
            [
                {"sweep": r["sweep"], "seeds": seeds, "jobs": jobs}
                | {"wall_min": _minutes(r["seconds"], jobs)}
                for r in out
            ]
        )
    return rows


def project_kitti(
    cache: str, prices: list[Prices], folds: Iterable[int], jobs: int = 2
) -> list[list[dict[str, Any]]]:
    """``make table-kitti`` (both tables' rows, one seed a fold) under each of ``prices``: one
    row with every stage stopping at its earliest, one with every stage running all its
    epochs."""
    built = _Jobs()
    folds = list(folds)
    sweep = [
        built.job(row_config(e, cache, *KITTI, f"data.folds.index={fold}"))
        for fold in folds
        for t in (1, 2)
        for e in experiments(t)
    ]
    rows = []
    for price in prices:
        out = []
        for earliest in (True, False):
            trained: set[str] = set()
            seconds = sum(job.seconds(price, trained, earliest) for job in sweep)
            out.append(
                {
                    "sweep": "table-kitti",
                    "folds": len(folds),
                    "epochs": "earliest stops" if earliest else "all",
                    "jobs": jobs,
                    "wall_min": _minutes(seconds, jobs),
                }
            )
        rows.append(out)
    return rows
