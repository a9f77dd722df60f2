"""Replaying a validation schedule on a logged curve gives what that schedule would have chosen,
because training does not depend on validation: checked against a real run at that schedule."""

from __future__ import annotations

import csv

import pytest

from nemo_lab.cli.main import main as cli
from nemo_lab.core.errors import DataError
from nemo_lab.run.replay import Choice, Curve, read_curves, replay, replay_command, replay_table
from nemo_lab.run.train import run
from tests.conftest import compose_config


def _curve(values: dict[int, float], last: int, max_epochs: int = 60) -> Curve:
    return Curve(None, "row", 0, "box", values, last, max_epochs)


def test_replay_stops_after_patience_and_keeps_the_first_best():
    curve = _curve({e: v for e, v in enumerate([5, 4, 4, 3, 3.5, 3, 3.2, 3.1, 2.9])}, last=8)
    assert replay(curve, 1, 3) == Choice(3.0, 3, 7, 7)  # epochs 4-6 not below 3 (a tie): stop
    assert replay(curve, 2, 2) == Choice(3.0, 3, 6, 3)  # epochs 1, 3, 5: 4, 3, 3 (a tie): stop
    assert replay(curve, 1, 6) is None  # would go on past the last epoch the run trained
    assert replay(curve, 3, 3) is None  # epochs 2, 5, 8 improve: the run stopped too early
    short = _curve({1: 2.0, 3: 1.0}, last=3, max_epochs=4)
    assert replay(short, 2, 8) == Choice(1.0, 3, 4, 2)  # ran to the last epoch
    assert replay(_curve({1: 2.0, 3: 1.0}, last=3), 1, 8) is None  # epoch 0 never validated


def test_a_validation_that_is_not_finite_stops_as_early_stopping_does():
    """EarlyStopping's ``check_finite`` stops at a NaN or inf score, which is never a best
    checkpoint; the replay had counted it as one more epoch without improvement."""
    for bad in (float("nan"), float("inf")):
        curve = _curve({0: 3.0, 1: 2.0, 2: bad, 3: 1.0}, last=3, max_epochs=4)
        assert replay(curve, 1, 8) == Choice(2.0, 1, 3, 3)
        assert replay(_curve({0: bad, 1: 1.0}, last=1, max_epochs=2), 1, 8) is None


def test_an_interval_is_replayed_as_the_trainer_runs_or_refuses_it():
    whole = _curve({0: 3.0, 1: 2.0, 2: 2.5, 3: 1.5}, last=3, max_epochs=4)
    assert replay(whole, 10, 8) == Choice(1.5, 3, 4, 1)  # longer than the stage: once, at its end
    eight = _curve({e: 1.0 for e in range(8)}, last=7, max_epochs=8)
    (line,) = replay_table([eight], [(3, 8)])
    assert "refused" in line and "8 epochs" in line  # epochs 2 and 5 only: the trainer refuses
    (line,) = replay_table([eight], [(4, 8)])
    assert "refused" not in line and "1@8" in line


SMOKE_ROW = (
    "+experiment=rnn_np",
    "debug=smoke",
    "logger=csv",
    "callbacks=early_stopping",
    "box.epochs=12",
    "box.optimizer.lr=1e-2",  # a noisy curve: schedules choose differently, one stops early
)


@pytest.fixture(scope="module")
def every_epoch(tmp_path_factory) -> Curve:
    """A run validated every epoch that never stops early: the whole curve."""
    folder = tmp_path_factory.mktemp("every_epoch")
    every = ("box.validate_every=1", "callbacks.early_stopping.patience=30")
    run(compose_config(*SMOKE_ROW, *every), folder)
    (curve,) = read_curves([str(folder)], "box")
    return curve


@pytest.mark.parametrize("every, patience", [(1, 2), (2, 2), (3, 2), (16, 2)])
def test_a_replayed_schedule_is_what_a_run_at_that_schedule_chooses(
    every_epoch, tmp_path, every, patience
):
    schedule = (f"box.validate_every={every}", f"callbacks.early_stopping.patience={patience}")
    coarse = run(compose_config(*SMOKE_ROW, *schedule), tmp_path)
    chosen = replay(every_epoch, every, patience)
    assert chosen is not None
    assert chosen.score == pytest.approx(coarse["best_val"]["value"], rel=1e-6)
    with (tmp_path / "csv" / "box" / "attempt_1" / "metrics.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert max(int(row["epoch"]) for row in rows if row["epoch"]) + 1 == chosen.epochs
    assert sum(1 for row in rows if row.get("val/ade_px_top1")) == chosen.validations
    assert list((tmp_path / "checkpoints" / "box").glob(f"best-epoch{chosen.best_epoch:03d}.ckpt"))


@pytest.mark.parametrize(
    ("cell", "says"),
    [("twelve", "'twelve' (expected float values)"), ("-3.5", "-3.5 (expected a value in [0,")],
)
def test_a_logged_curve_that_is_not_scores_is_named_with_its_line(
    every_epoch, tmp_path, capsys, cell, says
):
    """A negative ADE (no run logs one: a damaged or forged log) had been replayed as the best."""
    import shutil

    run = tmp_path / "run"
    shutil.copytree(every_epoch.folder, run)
    log = run / "csv" / "box" / "attempt_1" / "metrics.csv"
    lines = log.read_text().splitlines()
    header = lines[0].split(",")
    column = header.index("val/ade_px_top1")
    row = next(i for i in range(1, len(lines)) if lines[i].split(",")[column])
    cells = lines[row].split(",")
    cells[column] = cell
    lines[row] = ",".join(cells)
    log.write_text("\n".join(lines) + "\n")
    assert cli(["replay", f"runs={run}", "every=[1]", "patience=[5]"]) == 1
    err = capsys.readouterr().err
    assert f"metrics.csv:{row + 1}: val/ade_px_top1: {says}" in err


def test_a_run_resumed_ten_times_takes_its_latest_attempts_log(every_epoch, tmp_path):
    """Attempts were taken in text order, ``attempt_10`` before ``attempt_2``: an epoch logged
    again by the tenth attempt kept the second's value, and the figures drew the ninth."""
    import shutil

    from nemo_lab.run.figures import training_curves

    run = tmp_path / "run"
    shutil.copytree(every_epoch.folder, run)
    first = run / "csv" / "box" / "attempt_1"
    for attempt, scale in ((2, 2.0), (10, 0.5)):
        shutil.copytree(first, run / "csv" / "box" / f"attempt_{attempt}")
        log = run / "csv" / "box" / f"attempt_{attempt}" / "metrics.csv"
        lines = log.read_text().splitlines()
        column = lines[0].split(",").index("val/ade_px_top1")
        for i in range(1, len(lines)):
            cells = lines[i].split(",")
            if cells[column]:
                cells[column] = repr(float(cells[column]) * scale)
            lines[i] = ",".join(cells)
        log.write_text("\n".join(lines) + "\n")
    (curve,) = read_curves([str(run)], "box")
    assert curve.values == pytest.approx({e: v * 0.5 for e, v in every_epoch.values.items()})
    drawn = training_curves(run)["box"]["val/ade"]["value"]
    assert drawn == pytest.approx([v * 0.5 for _, v in sorted(every_epoch.values.items())])


def test_runs_of_numbered_folds_and_of_the_development_split_are_replayed(every_epoch, tmp_path):
    """A fold's index is a number or ``dev`` (``data.folds.index=dev``): both are read, and
    listed numbered folds first, in order."""
    import shutil

    from omegaconf import OmegaConf

    from nemo_lab.core.runfolder import CONFIG_FILE
    from nemo_lab.run.replay import _order

    for name, index in (("dev", "dev"), ("fold10", 10), ("fold2", 2)):
        run = tmp_path / name
        shutil.copytree(every_epoch.folder, run)
        cfg = OmegaConf.load(run / CONFIG_FILE)
        cfg.data.folds = {"count": 12, "index": index}
        (run / CONFIG_FILE).write_text(OmegaConf.to_yaml(cfg))
    curves = read_curves([str(tmp_path)], "box")
    assert [c.fold for c in sorted(curves, key=_order)] == [2, 10, "dev"]
    (line,) = replay_table(curves, [(1, 30)])
    score = f"{every_epoch.values[min(every_epoch.values, key=every_epoch.values.get)]:.4g}"
    assert line.endswith(" | " + " ".join([f"{score}@{every_epoch.max_epochs}"] * 3))


def test_a_copied_run_folder_and_a_schedule_given_twice_are_each_counted_once(
    every_epoch, tmp_path, capsys, caplog
):
    """The report's rule: a copy is the same run (config, seed, fold), not a second seed."""
    import shutil

    shutil.copytree(every_epoch.folder, tmp_path / "copy")
    runs = [str(every_epoch.folder), str(tmp_path / "copy")]
    assert len(read_curves(runs, "box")) == 1
    assert "the same run as" in caplog.text and "counted once" in caplog.text
    capsys.readouterr()
    assert cli(["replay", f"runs=[{','.join(runs)}]", "every=[1,1]", "patience=[30,30]"]) == 0
    (line,) = [line for line in capsys.readouterr().out.splitlines() if "every 1" in line]
    assert line.count("@") == 1


def test_bad_settings_and_runs_without_the_stage_are_named(tmp_path):
    with pytest.raises(DataError, match="every"):
        replay_command([str(tmp_path)], [0], [8], "box")
    with pytest.raises(DataError, match="stage"):
        read_curves([str(tmp_path)], "decoder")


@pytest.mark.parametrize(
    ("damage", "says"),
    [  # before: AttributeError, ValueError and TypeError tracebacks, or a curve of 0 epochs
        ({"box": "rnn"}, r"config\.yaml: box: str"),
        ({"box.epochs": "8"}, r"config\.yaml: box\.epochs: str '8'"),
        ({"box.epochs": None}, r"config\.yaml: box\.epochs: NoneType"),
        ({"box.epochs": 0}, r"config\.yaml: box\.epochs: 0 \(expected >= 1\)"),
        ({"trainer.max_epochs": [8]}, r"config\.yaml: trainer\.max_epochs: list"),
    ],
)
def test_a_config_that_cannot_say_a_stages_epochs_is_named(every_epoch, tmp_path, damage, says):
    import shutil

    from omegaconf import OmegaConf

    from nemo_lab.core.runfolder import CONFIG_FILE

    shutil.copytree(every_epoch.folder, tmp_path / "run")
    cfg = OmegaConf.to_container(OmegaConf.load(tmp_path / "run" / CONFIG_FILE))
    for key, value in damage.items():
        *parents, leaf = key.split(".")
        node = cfg
        for part in parents:
            node = node[part]
        node[leaf] = value
    (tmp_path / "run" / CONFIG_FILE).write_text(OmegaConf.to_yaml(cfg))
    with pytest.raises(DataError, match=says):
        read_curves([str(tmp_path)], "box")
