"""The table sweeps projected from a bench run (``bench/projection.py``): ``make tables`` from
the synthetic world's measured steps and forecasts, ``make table-kitti`` from steps and
forecasts measured on KITTI's own data (fold 0) at ``profile=kitti``'s sizes; both also at the
arithmetic floor (the same run's fp32 matmul peak) and at the issue's reference peak.

KITTI's steps are also measured at ``MEMBERS`` times their batch, in turn with the steps alone
(``ROUNDS`` passes over all of them: this machine's speed drifts over minutes): what one step of
that many stages trained as one would cost (an ensemble of folds or rows, each kernel that many
times larger). A true ensemble runs the same operators on tensors as large, its matrix products
batched over its members' own weights, and updates that many times the weights, so it is not
expected to be cheaper: a member's share of the step bounds what batching stages can gain, and
``make table-kitti`` is projected at each ``MEMBERS``' shares too (4: the sweep's folds, the
identical stages it trains, a fold ensemble), and with training free (``forecasts_wall_min``:
its validation, calibration and test forecasts alone, which no batching of training saves).
(A joint step's larger batch also holds more windows of each scene, whose ego stream it decodes
once, so it flatters the joint stage's members further.)"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from nemo_lab.bench.inference import mode_ms
from nemo_lab.bench.projection import KITTI, Prices, project_kitti, project_sweeps
from nemo_lab.bench.rows import row_config, row_tasks
from nemo_lab.bench.timing import against_peak
from nemo_lab.bench.training import bench_training
from nemo_lab.run.build import train_batch_size

log = logging.getLogger(__name__)

REFERENCE_PEAK_GFLOPS = 92.6  # the README bench's fp32 peak, which the speed targets are set at
TABLE_SEEDS = 5  # what `make tables` runs (the Makefile's SEEDS, 0-4)
KITTI_FOLDS = range(4)  # what `make table-kitti` runs: 4 folds x 1 seed
# The (row, stream) whose training step prices each stage kind: RNN-AE's ego stage (the one
# Table I's RNN-AE trains too) and joint stage, RNN-NP's box stage alone; RNN-AE's forecasts
# price each stream's modes
KINDS = {"ego": ("rnn_ae", "ego"), "box": ("rnn_np", "box"), "joint": ("rnn_ae", "box")}
MEMBERS = (4, 16)  # stages trained as one (4: the sweep's folds): each step at F x its batch
STEPS = 40  # training steps measured of each kind (fewer where an epoch is shorter)
ROUNDS = 3  # passes over every step measured (the median pass is kept)
FOLD_0 = (*KITTI, "data.folds.index=0")  # the fold whose steps and forecasts price the sweep


def _merged(
    measured: list[dict[str, Any]],
    floor: list[dict[str, Any]],
    reference: list[dict[str, Any]],
    batched: dict[int, list[dict[str, Any]]] | None = None,
    forecasts: list[dict[str, Any]] | None = None,
) -> list[dict[str, Any]]:
    """One row per sweep: its measured projection (and, given, with every training step at a
    member's share of each batched step, and with training free: its forecasts alone), at this
    run's floor and at the reference."""
    rows = []
    for i, (m, f, r) in enumerate(zip(measured, floor, reference, strict=True)):
        row = {k: v for k, v in m.items() if k != "wall_min"}
        row["projected_wall_min"] = m["wall_min"]
        for members, projected in (batched or {}).items():
            row[f"projected_wall_min_{members}_batched"] = projected[i]["wall_min"]
        if forecasts is not None:
            row["forecasts_wall_min"] = forecasts[i]["wall_min"]
        row["floor_wall_min"] = f["wall_min"]
        row[f"floor_wall_min_at_{REFERENCE_PEAK_GFLOPS}"] = r["wall_min"]
        rows.append(row)
    return rows


def _floors(peak: float) -> list[Prices]:
    return [Prices(peak_gflops=peak), Prices(peak_gflops=REFERENCE_PEAK_GFLOPS)]


def synthetic_projection(
    report: dict[str, Any], step_ms: dict[str, float], ego: tuple[Any, Any], cache: str, k: int
) -> dict[str, Any]:
    """``make tables`` projected (``sweeps``) from ``step_ms``, the eager steps of each kind,
    and ``mode_ms``: one agent's one mode of RNN-AE's ego stream (``ego``: its data module and
    task, measured here) and of its box stream (the 128-agent inference row)."""
    box = next(r for r in report["inference"] if r["agents"] == 128)
    ego_dm, ego_task = ego
    modes = {"ego": mode_ms(ego_task, ego_dm, 128, k, 9), "box": box["batched_ms"] / (128 * k)}
    prices = [Prices(step_ms, modes), *_floors(report["matmul_peak_gflops"])]
    return {
        "mode_ms": {stream: round(ms, 5) for stream, ms in modes.items()},
        "sweeps": _merged(*project_sweeps(cache, prices, seeds=TABLE_SEEDS)),
    }


def kitti_projection(report: dict[str, Any], cache: str, k: int) -> dict[str, Any] | str:
    """``make table-kitti`` projected (``sweeps``) with the prices measured on KITTI (``steps``:
    a training step of each kind, its arithmetic and share of the peak; ``mode_ms`` of each
    stream; ``batching``: the steps at ``MEMBERS`` times their batch), or why not (no KITTI
    data where ``data=kitti`` reads)."""
    rows = {row for row, _ in KINDS.values()}
    configs = {row: row_config(row, cache, *FOLD_0) for row in rows}
    root = Path(configs["rnn_ae"].data.root)
    if not root.is_dir():
        return f"skipped: no KITTI data at {root}"
    log.info("bench: KITTI fold 0, training steps and forecasts at profile=kitti")
    peak = report["matmul_peak_gflops"]
    tasks = {row: row_tasks(cfg) for row, cfg in configs.items()}
    timed = _interleaved(configs, tasks, cache)
    steps = [
        {**step, **against_peak(step["step_mflop"], step["step_ms"], peak)}
        for (_, members), step in timed.items()
        if members == 1
    ]
    modes = {stream: mode_ms(t, d, 128, k, 9) for stream, (d, t) in tasks["rnn_ae"].items()}
    batching = _batching(timed, peak)
    log.info("bench: make table-kitti projected")
    shares = [
        Prices({r["task"]: r["member_ms"] for r in batching if r["members"] == members}, modes)
        for members in MEMBERS
    ]
    prices = [
        Prices({r["task"]: r["step_ms"] for r in steps}, modes),
        *_floors(peak),
        *shares,
        Prices({r["task"]: 0.0 for r in steps}, modes),  # training free: what it cannot save
    ]
    measured, floor, reference, *batched, forecasts = project_kitti(cache, prices, KITTI_FOLDS)
    return {
        "steps": steps,
        "mode_ms": {stream: round(ms, 5) for stream, ms in modes.items()},
        "batching": batching,
        "sweeps": _merged(
            measured, floor, reference, dict(zip(MEMBERS, batched, strict=True)), forecasts
        ),
    }


def _interleaved(
    configs: dict[str, Any], tasks: dict[str, Any], cache: str
) -> dict[tuple[str, int], dict[str, Any]]:
    """Each kind's training step alone (``tasks``: its row's streams) and at ``MEMBERS`` times
    its batch, keyed (kind, members): ``ROUNDS`` passes, each measuring every step once in
    turn, so the machine's drift over the minutes this takes hits the steps alike; each
    step's median pass."""
    built = {}
    for kind, (row, stream) in KINDS.items():
        built[kind, 1] = tasks[row][stream]
        batch = train_batch_size(configs[row], stream)
        for members in MEMBERS:
            override = f"{stream}.batch_size={members * batch}"
            cfg = row_config(row, cache, *FOLD_0, override)
            built[kind, members] = row_tasks(cfg)[stream]
    passes: dict[tuple[str, int], list[dict[str, Any]]] = {key: [] for key in built}
    for i in range(ROUNDS):
        log.info("bench: KITTI training steps alone and %s stages as one, pass %d", MEMBERS, i + 1)
        for (kind, members), (dm, task) in built.items():
            passes[kind, members].append(bench_training(kind, task, dm, STEPS, repeats=1))
    return {
        key: sorted(runs, key=lambda r: r["step_ms"])[ROUNDS // 2] for key, runs in passes.items()
    }


def _batching(timed: dict[tuple[str, int], dict[str, Any]], peak: float) -> list[dict[str, Any]]:
    """Each kind's step at ``MEMBERS`` times its batch: the whole step (``step_ms``), a member's
    share (``member_ms``: one batch's worth of it), its gain over the step alone (measured in
    the same passes) and the step's share of the peak."""
    rows = []
    for (kind, members), step in timed.items():
        if members == 1:
            continue
        alone = timed[kind, 1]
        # a member's share: the epoch's last batch may be short (the mean batch, not F x B)
        member_ms = step["step_ms"] * alone["batch"] / step["batch"]
        rows.append(
            {
                "task": kind,
                "members": members,
                "batch": step["batch"],
                "steps": step["steps"],
                "step_ms": step["step_ms"],
                "member_ms": round(member_ms, 2),
                "gain": round(alone["step_ms"] / member_ms, 2),
                "step_mflop": step["step_mflop"],
                **against_peak(step["step_mflop"], step["step_ms"], peak),
            }
        )
    return rows
