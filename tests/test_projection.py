"""The sweep projection (``bench/projection.py``): where early stopping can stop a stage at the
earliest (as the Trainer built from the same config stops it), shared ego stages counted once,
the floor as the rows' own arithmetic, and ``make table-kitti`` between its earliest stops and
all its epochs."""

from __future__ import annotations

from types import SimpleNamespace

import lightning as L
import pytest
import torch

from nemo_lab.bench import projection, sweeps
from nemo_lab.bench.inference import forecast_flops
from nemo_lab.bench.projection import Prices, project_kitti, project_sweeps
from nemo_lab.bench.rows import row_config
from nemo_lab.bench.training import BACKWARD_FACTOR
from nemo_lab.run import build
from tests.conftest import SHARED_KITTI, compose_config


class _NeverBetter(L.LightningModule):
    """A stage whose validation score never improves on its first."""

    def __init__(self) -> None:
        super().__init__()
        self.weight = torch.nn.Parameter(torch.zeros(1))

    def training_step(self, batch, batch_idx):
        return (self.weight - batch[0]).pow(2).mean()

    def validation_step(self, batch, batch_idx):
        self.log("val/score", 1.0)

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)

    def train_dataloader(self):
        return torch.utils.data.DataLoader(torch.utils.data.TensorDataset(torch.ones(4, 1)))

    val_dataloader = train_dataloader


@pytest.mark.parametrize(
    ("overrides", "earliest"),
    [
        # validated every 2nd epoch, patience 3 epochs = 2 validations: stops at the 3rd (6)
        (("callbacks=early_stopping", "box.validate_every=2", "box.patience=3"), 6),
        # the callback's own patience (5 epochs: 5 validations at one an epoch)
        (("callbacks=early_stopping", "box.validate_every=1"), 6),
        (("callbacks=early_stopping", "box.patience=20"), 20),  # never before its last epoch
        (("callbacks=early_stopping", "box.patience=1", "+trainer.min_epochs=4"), 4),
        ((), 20),  # no early stopping: all its epochs
    ],
)
def test_earliest_epochs_is_where_the_trainer_stops_a_stage_that_never_improves(
    tmp_path, overrides, earliest
):
    cfg = compose_config("experiment=rnn_np", "box.epochs=20", "logger=none", *overrides)
    assert build.earliest_epochs(cfg, "box") == earliest
    assert build.stage_epochs(cfg, "box") == 20
    trainer, _ = build.trainer(cfg, tmp_path, "box", 20, "val/score")
    trainer.fit(_NeverBetter())
    assert trainer.current_epoch == earliest


def test_projection_counts_a_shared_ego_stage_once_and_every_box_stage(tmp_path, monkeypatch):
    monkeypatch.setattr(
        projection, "row_config", lambda exp, cache: row_config(exp, cache, "debug=smoke")
    )
    prices = [Prices({"ego": 1000.0, "box": 1000.0, "joint": 1000.0}, {"ego": 0.0, "box": 0.0})]

    def minutes(rows: list[str]) -> float:
        monkeypatch.setattr(projection, "experiments", lambda table: rows)
        return project_sweeps(str(tmp_path), prices, seeds=1, jobs=1)[0][1]["wall_min"]

    one_box = minutes(["rnn_np"])
    assert one_box > 0 and minutes(["rnn_np", "rnn_np"]) == pytest.approx(2 * one_box, abs=0.11)
    joint = minutes(["rnn_ap"])
    ego = minutes(["ego/rnn_a"])
    assert minutes(["rnn_ap", "rnn_a"]) == pytest.approx(2 * joint - ego, abs=0.11)
    # make tables: Table II's RNN-A loads the ego stage Table I's RNN-A trained (tests cost 0)
    monkeypatch.setattr(projection, "experiments", {1: ["ego/rnn_a"], 2: ["rnn_a"]}.get)
    table1, table2, both = project_sweeps(str(tmp_path), prices, seeds=1, jobs=1)[0]
    assert [r["sweep"] for r in (table1, table2, both)] == ["table1", "table2", "tables"]
    assert both["wall_min"] == pytest.approx(table2["wall_min"], abs=0.11)
    assert table1["wall_min"] == pytest.approx(ego, abs=0.11)


@pytest.mark.parametrize(("experiment", "stream"), [("rnn_np", "box"), ("ego/rnn_a", "ego")])
def test_forecasts_are_priced_by_the_modes_each_pass_decodes(tmp_path, experiment, stream):
    """At one ms an agent's mode and free steps: a point row decodes one mode at every
    validation, the calibration (also on train, its residuals) and the test; a row whose modes
    differ K at validation and calibration, max(K, 20) at the test."""
    cfg = row_config(experiment, str(tmp_path), "debug=smoke")
    job = projection._Jobs().job(cfg)
    (stage,) = job.stages
    n = stage.windows
    validations = build.stage_epochs(cfg, stream) // build.validation_interval(cfg, stream)
    if stage.task.modes_differ:
        k = int(cfg.k)
        expected = (validations + 1) * n["val"] * k + n["test"] * build.eval_modes(k)
    else:
        expected = (validations + 1) * n["val"] + n["test"] + n["train"]
    prices = Prices({stage.kind: 0.0}, {stream: 1.0})
    assert job.seconds(prices, set()) == pytest.approx(expected / 1000)
    assert stage.task.modes_differ == (experiment == "ego/rnn_a")


def _split_flops(task, dm, split: str, modes: int) -> int:
    """A split's windows forecast together, a box row's ego stream once per scene."""
    scene = dm.sets[split].windows.scene
    scenes = None if scene is None else len(torch.unique(scene))
    return forecast_flops(task, len(dm.sets[split]), modes, int(dm.cfg.t_obs), scenes=scenes)


def test_the_floor_is_the_rows_own_arithmetic_at_the_peak(tmp_path):
    """An RNN-AE job (ego stage, then the joint stage) at the floor: every epoch's training
    windows (forward and backward), every validation, the calibration and the test, each the
    arithmetic ``forecast_flops`` counts, the box row's ego stream once per scene (training
    batches of whole scenes: once an epoch)."""
    cfg = row_config("rnn_ae", str(tmp_path), "debug=smoke", "data.train_batches=scenes")
    job = projection._Jobs().job(cfg)
    k, peak = int(cfg.k), 50.0
    expected = 0.0
    for stream in ("ego", "box"):
        dm = build.data_module(cfg, stream)
        task = build.task(cfg, stream, dm, build.meta(cfg, dm.data, None, "bench"))
        epochs = build.stage_epochs(cfg, stream)
        validations = epochs // build.validation_interval(cfg, stream)
        expected += epochs * BACKWARD_FACTOR * _split_flops(task, dm, "train", 1)
        expected += (validations + 1) * _split_flops(task, dm, "val", k)
        expected += _split_flops(task, dm, "test", build.eval_modes(k))
    assert job.seconds(Prices(peak_gflops=peak), set()) == pytest.approx(expected / peak / 1e9)
    # A shared ego stage: only its training is left out
    assert job.seconds(Prices(peak_gflops=peak), {job.ego_key}) < expected / peak / 1e9


def test_a_shuffled_epoch_decodes_the_ego_stream_once_per_scene_of_each_batch():
    """The scenes a batch of shuffled windows is expected to hold, against shuffles drawn."""
    sizes = [1, 2, 3, 5, 8, 13, 21]
    scene = torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(sizes))
    dm = SimpleNamespace(
        sets={s: SimpleNamespace(windows=SimpleNamespace(scene=scene)) for s in projection.SPLITS}
    )
    decodes = projection._ego_decodes(dm, 8, "windows")
    assert decodes["val"] == decodes["test"] == len(sizes)  # evaluation: a scene's windows together
    assert projection._ego_decodes(dm, 8, "scenes")["train"] == len(sizes)
    generator = torch.Generator().manual_seed(0)
    drawn = []
    for _ in range(4000):
        order = scene[torch.randperm(len(scene), generator=generator)]
        drawn.append(sum(len(torch.unique(b)) for b in order.split(8)))
    assert decodes["train"] == pytest.approx(sum(drawn) / len(drawn), abs=0.6)
    assert len(sizes) < decodes["train"] < len(scene)


@pytest.mark.skipif(not SHARED_KITTI.is_dir(), reason="../shared/data/kitti_tracking absent")
def test_kitti_projection_runs_box_stages_from_their_earliest_stop_to_all_epochs(
    tmp_path, monkeypatch
):
    monkeypatch.setenv("NEMO_LAB_KITTI", str(SHARED_KITTI))
    monkeypatch.setattr(projection, "experiments", {1: [], 2: ["rnn_np"]}.get)
    prices = [Prices({"box": 1000.0}, {"box": 0.0})]
    earliest, every_epoch = project_kitti(str(tmp_path), prices, folds=[0], jobs=1)[0]
    assert (earliest["epochs"], every_epoch["epochs"]) == ("earliest stops", "all")
    cfg = row_config("rnn_np", str(tmp_path), *sweeps.FOLD_0)
    steps = len(build.data_module(cfg, "box").sets["train"]) / build.train_batch_size(cfg, "box")
    # profile=kitti: validated every 4th epoch, patience 8 epochs (2 validations): 12 of 60
    assert (build.earliest_epochs(cfg, "box"), build.stage_epochs(cfg, "box")) == (12, 60)
    assert earliest["wall_min"] == pytest.approx(12 * steps / 60, abs=0.06)
    assert every_epoch["wall_min"] == pytest.approx(60 * steps / 60, abs=0.06)


def test_kitti_projection_says_why_not_without_kitti_data(tmp_path, monkeypatch):
    from nemo_lab.bench.sweeps import kitti_projection

    monkeypatch.setenv("NEMO_LAB_KITTI", str(tmp_path / "no_kitti"))
    reason = kitti_projection({"matmul_peak_gflops": 1.0}, str(tmp_path), 10)
    assert reason == f"skipped: no KITTI data at {tmp_path / 'no_kitti'}"


@pytest.mark.skipif(not SHARED_KITTI.is_dir(), reason="../shared/data/kitti_tracking absent")
def test_kitti_batching_prices_a_stage_by_its_share_of_a_step_at_f_times_its_batch(
    tmp_path, monkeypatch
):
    monkeypatch.setenv("NEMO_LAB_KITTI", str(SHARED_KITTI))
    monkeypatch.setattr(projection, "experiments", {1: [], 2: ["rnn_np"]}.get)
    monkeypatch.setattr(sweeps, "KITTI_FOLDS", [0])
    monkeypatch.setattr(sweeps, "mode_ms", lambda *args: 0.0)
    asked = []
    drift = [1.0, 3.0, 2.0]  # the machine's speed in each pass: the median pass is the last
    per_pass = len(sweeps.KINDS) * (1 + len(sweeps.MEMBERS))  # each kind alone and batched

    def step(kind, task, dm, steps, repeats):  # 10 ms a step and 1 ms a window, times the drift
        asked.append((kind, dm.batch_size, repeats))
        ms = (10.0 + dm.batch_size) * drift[(len(asked) - 1) // per_pass]
        return {"task": kind, "batch": dm.batch_size, "steps": 1, "step_ms": ms, "step_mflop": 1}

    monkeypatch.setattr(sweeps, "bench_training", step)
    monkeypatch.setattr(sweeps, "against_peak", lambda *args: {})
    out = sweeps.kitti_projection({"matmul_peak_gflops": 1.0}, str(tmp_path), 10)
    # profile=kitti: ego batch 32, box 64; each pass times each kind alone, then at 4 and 16
    # times its batch, once each
    batches = {"ego": 32, "box": 64, "joint": 64}
    one_pass = [(kind, f * batches[kind], 1) for kind in sweeps.KINDS for f in (1, *sweeps.MEMBERS)]
    assert asked == one_pass * sweeps.ROUNDS
    box = {r["members"]: r for r in out["batching"] if r["task"] == "box"}
    assert box[16]["member_ms"] == pytest.approx(2 * (10 + 16 * 64) / 16, abs=0.01)
    assert box[16]["gain"] == pytest.approx(2 * (10 + 64) / box[16]["member_ms"], abs=0.01)
    # each batched sweep: rnn_np's box stage at its share of that step (no forecast cost)
    cfg = row_config("rnn_np", str(tmp_path), *sweeps.FOLD_0)
    steps = len(build.data_module(cfg, "box").sets["train"]) / 64
    earliest, every_epoch = out["sweeps"]
    for members in sweeps.MEMBERS:
        assert earliest[f"projected_wall_min_{members}_batched"] == pytest.approx(
            12 * steps * box[members]["member_ms"] / 120_000, abs=0.06
        )
    assert every_epoch["projected_wall_min"] == pytest.approx(
        60 * steps * 2 * 74 / 120_000, abs=0.06
    )
    assert earliest["forecasts_wall_min"] == every_epoch["forecasts_wall_min"] == 0.0
