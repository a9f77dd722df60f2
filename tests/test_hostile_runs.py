"""Hostile checkpoints, run folders and settings: each class with several variants.

Classes (README, Reliability): checkpoints from anywhere but a local file (or that would run
code, or are truncated or foreign); run folders that would lie (a resume with another config,
two runs into one folder, lost CSV history); values that mean "forever"; and user errors that
must be one line, not a traceback.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from nemo_lab.cli.main import main as cli
from nemo_lab.core.errors import ConfigError, DataError
from nemo_lab.core.provenance import source_digest
from nemo_lab.core.runfolder import RunFolder
from nemo_lab.data.unread import check_given_read
from nemo_lab.report.cli import report
from nemo_lab.run.checkpoint import load_task, read_checkpoint
from nemo_lab.run.checks import check_config
from nemo_lab.run.overrides import given_data_keys
from nemo_lab.run.train import run
from tests.cli import run_nemo_lab
from tests.conftest import compose_config

SMOKE = ("debug=smoke", "logger=csv")


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A finished two-stage smoke run (rnn_p_imu): ego and joint checkpoints."""
    out = tmp_path_factory.mktemp("trained") / "run"
    run(compose_config("experiment=rnn_p_imu", *SMOKE), out, experiment="rnn_p_imu")
    return out


def as_if_killed(folder: Path) -> Path:
    """A finished run folder as a SIGKILL before the end would have left it: no metrics, no
    outcome of the last attempt (so ``ckpt_path=last`` resumes it)."""
    record = json.loads((folder / "run.json").read_text())
    record["attempts"][-1].pop("finished", None)
    (folder / "run.json").write_text(json.dumps(record))
    (folder / "metrics.json").unlink(missing_ok=True)
    return folder


class _Exploit:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


# ---- 5. checkpoints from anywhere but a local file ------------------------------------------


@pytest.mark.parametrize(
    "address", ["http://example.com/m.ckpt", "https://x/y.ckpt", "file:///tmp/x.ckpt", "s3://b/k"]
)
def test_checkpoint_addresses_are_refused_everywhere(address, tmp_path):
    with pytest.raises(DataError, match="is an address, not a local file"):
        read_checkpoint(address)
    cfg = compose_config("experiment=rnn_p_imu", *SMOKE, f"ckpt_path={address}")
    with pytest.raises(DataError, match="is an address"):
        run(cfg, tmp_path / "run")
    assert not (tmp_path / "run" / "run.json").exists()
    assert cli(["export", f"ckpt={address}", f"out={tmp_path / 'f.pt'}"]) == 1


def _hostile_files(tmp_path: Path, trained: Path) -> dict[str, Path]:
    marker = tmp_path / "pwned"
    files = {
        "pickle that runs code": tmp_path / "evil.ckpt",
        "truncated": tmp_path / "cut.ckpt",
        "plain tensor": tmp_path / "tensor.ckpt",
        "state dict without hyper-parameters": tmp_path / "bare.ckpt",
        "another library's checkpoint": tmp_path / "foreign.ckpt",
        "FIFO": tmp_path / "fifo.ckpt",
        "not a checkpoint at all": tmp_path / "text.ckpt",
    }
    torch.save(
        {"state_dict": {}, "hyper_parameters": _Exploit(marker)}, files["pickle that runs code"]
    )
    good = next((trained / "checkpoints" / "joint").glob("best-*.ckpt")).read_bytes()
    files["truncated"].write_bytes(good[: len(good) // 2])
    torch.save(torch.zeros(3), files["plain tensor"])
    torch.save({"state_dict": {"w": torch.zeros(2)}}, files["state dict without hyper-parameters"])
    torch.save(
        {"state_dict": {}, "hyper_parameters": {"lr": 0.1, "layers": 3}},
        files["another library's checkpoint"],
    )
    os.mkfifo(files["FIFO"])
    files["not a checkpoint at all"].write_text("hello")
    return files


def test_hostile_checkpoints_are_clear_errors_and_run_nothing(tmp_path, trained):
    files = _hostile_files(tmp_path, trained)
    for case, path in files.items():
        with pytest.raises(DataError) as err:
            load_task(path)
        assert path.name in str(err.value), case
    assert not (tmp_path / "pwned").exists()
    evil = files["pickle that runs code"]
    cfg = compose_config("experiment=rnn_p_imu", *SMOKE, f"ckpt_path={evil}")
    with pytest.raises(DataError, match=r"evil\.ckpt: ckpt: not a readable checkpoint"):
        run(cfg, tmp_path / "resume")
    assert cli(["eval", f"ckpt={evil}", f"hydra.run.dir={tmp_path / 'ev'}"]) == 1
    assert not (tmp_path / "pwned").exists() and not (tmp_path / "ev").exists()


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (("k=20000",), "data.eval_rollouts: 16384 < the 20000 modes"),
        (("threads=4096",), "threads"),
        # another horizon failed in the decoder; another past or frame interval scored silently
        (("data.t_pred=10",), "data.t_pred: 10 (expected 20, the model's"),
        (("data.t_obs=5",), "data.t_obs: 5 (expected 10, the model's"),
        (("data.synthetic.dt=0.2",), "dt: the data's frames are 0.2 s apart (expected 0.1 s"),
        # data settings only training checked: a stride of 0 scored windows cut by a division
        # by zero; a batch of 0 was named as an eval_rollouts problem
        (("data.box_stride=0",), "data.box_stride: 0 (expected a whole number >= 1)"),
        (("data.eval_batch_size=0",), "data.eval_batch_size: 0 (expected a whole number"),
        (("data.mirror=2",), "data.mirror: 2.0"),
        # part of the split scored as all of it (Lightning refused a fraction, with a traceback)
        (("trainer.limit_test_batches=0.3",), "trainer.limit_test_batches: 0.3, but an eval"),
        (("trainer.limit_test_batches=1",), "trainer.limit_test_batches: 1, but an evaluation"),
        # a training setting: taken, and it did nothing
        (("trainer.max_epochs=5",), "trainer.max_epochs: 5, but an evaluation trains nothing"),
        # an optional group: a misspelt dataset was ignored, and the model's own data scored
        (("data=kiti",), "Could not find 'data/kiti'"),
        # settings the data does not read were ignored: the model's own world scored
        (("data.root=/tmp",), "data.root: set, but data=synthetic does not read it"),
        (("data.kitti.dt=0.2",), "data.kitti.dt: set, but data=synthetic does not read it"),
        (("data=kitti", "data.bad_tracks=drop"), "data.bad_tracks: set, but data=kitti"),
        (("data=kitti", "data.split.seed=1"), "data.split.seed: set, but data.folds splits"),
        # RNN-P (IMU)'s modes are one forecast: recorded in metrics.json, and nothing changed
        (("predictive_first=true",), "predictive_first: True for a row whose K modes are one"),
        # each run's own folder: a given one had been ignored
        (("paths.output_dir=/elsewhere",), "paths.output_dir: given, but each run sets it"),
    ],
)
def test_an_eval_refused_for_its_settings_leaves_no_folder(trained, tmp_path, capsys, args, says):
    """The config copy it wrote first is no result: the folder goes, as after a train error."""
    out = tmp_path / "ev"
    assert cli(["eval", f"ckpt={trained}", *args, f"hydra.run.dir={out}"]) == 1
    err = capsys.readouterr().err
    assert says in err
    if "model's" in says or "the data's" in says:  # the model's value named with its file
        assert str(trained / "checkpoints" / "final.ckpt") in err
    assert not out.exists()


@pytest.mark.parametrize("given", [[], ["ckpt="]], ids=["no ckpt", "an empty ckpt"])
def test_an_eval_without_a_checkpoint_is_one_line_and_leaves_no_folder(tmp_path, capsys, given):
    """Without ``ckpt`` it had been omegaconf's MissingMandatoryValue traceback."""
    out = tmp_path / "ev"
    assert cli(["eval", *given, f"hydra.run.dir={out}"]) == 1
    err = capsys.readouterr().err
    assert "config: ckpt: not given" in err and "Traceback" not in err
    assert not out.exists()


def test_a_run_that_did_not_finish_is_no_model_and_a_stage_file_is_scored_with_a_warning(
    trained, tmp_path, capsys
):
    """A run folder without ``final.ckpt`` had been scored through its last stage's best
    checkpoint, uncalibrated and perhaps half-trained, without a word."""
    import shutil

    unfinished = tmp_path / "run"
    shutil.copytree(trained, unfinished)
    (unfinished / "checkpoints" / "final.ckpt").unlink()
    says = "ckpt: no checkpoints/final.ckpt: not a finished run (its stages left checkpoints/"
    for command in (
        ["eval", f"ckpt={unfinished}", f"hydra.run.dir={tmp_path / 'ev'}"],
        ["export", f"ckpt={unfinished}", f"out={tmp_path / 'm.pt'}"],
    ):
        assert cli(command) == 1
        assert f"{unfinished}: {says}" in capsys.readouterr().err
    assert not (tmp_path / "ev").exists() and not (tmp_path / "m.pt").exists()
    stage = next((unfinished / "checkpoints" / "joint").glob("best-*.ckpt"))
    assert cli(["eval", f"ckpt={stage}", f"hydra.run.dir={tmp_path / 'ev'}"]) == 0
    logged = (tmp_path / "ev" / "app.log").read_text()
    assert "a training checkpoint of the joint stage, taken before calibration" in logged


@pytest.mark.parametrize(
    ("setting", "says"),
    [
        ("prior=true", "prior: true for a row without an ego prior"),
        ("prior=constant", "prior: constant for a row without an ego prior"),
        ("masks=2", "masks: 2 for a row without MC dropout"),
    ],
)
def test_an_eval_setting_a_row_has_nothing_for_is_refused(tmp_path, capsys, setting, says):
    """Before: Const-Vel evaluated "with the true ego prior" (or with 2 dropout masks, so
    recorded in its metrics.json) scored as it always does."""
    run(compose_config("experiment=const_vel", *SMOKE), tmp_path / "run")
    out = tmp_path / "ev"
    assert cli(["eval", f"ckpt={tmp_path / 'run'}", setting, f"hydra.run.dir={out}"]) == 1
    assert says in capsys.readouterr().err
    assert not out.exists()


def test_a_fixed_ego_prior_for_a_row_whose_modes_are_its_ego_futures_is_refused(tmp_path, capsys):
    """RNN-AP's box stream is a point forecast: its K modes are its K ego futures, so under the
    true (or a constant) ego future they are one. ``eval prior=true`` had ended in a
    ``ValueError`` traceback from the min-error curve ("expected 20 samples, got 1")."""
    run(compose_config("experiment=rnn_ap", *SMOKE), tmp_path / "run")
    for prior in ("true", "constant"):
        out = tmp_path / f"ev_{prior}"
        command = ["eval", f"ckpt={tmp_path / 'run'}", f"prior={prior}", f"hydra.run.dir={out}"]
        assert cli(command) == 1
        said = capsys.readouterr().err
        assert f"prior: {prior} for a row whose modes differ by its ego futures only" in said
        assert "expected 20 samples" not in said and not out.exists()


def test_a_forecast_on_orb_odometry_alone_is_refused_for_it_scores_nothing(tmp_path, capsys):
    """ORB steps are up to scale: an ego forecast on them has no path in metres. A Table I row on
    ORB had trained and written a metrics.json of None; ``eval`` of a Table II ORB row's ego-stage
    checkpoint likewise. A Table II row reading ORB as its prior scores its boxes."""
    cfg = compose_config("experiment=ego/rnn", "ego/odometry=orb", *SMOKE)
    with pytest.raises(ConfigError, match=r"ego/odometry: orb on a Table I row"):
        check_config(cfg)
    run(compose_config("experiment=rnn_p_orb", *SMOKE), tmp_path / "run")
    stage = next((tmp_path / "run" / "checkpoints" / "ego").glob("best-*.ckpt"))
    out = tmp_path / "ev"
    assert cli(["eval", f"ckpt={stage}", f"hydra.run.dir={out}"]) == 1
    said = capsys.readouterr().err
    assert f"{stage}: ckpt: an ego stream on ORB odometry" in said and not out.exists()
    assert cli(["eval", f"ckpt={tmp_path / 'run'}", f"hydra.run.dir={out}"]) == 0
    assert json.loads((out / "metrics.json").read_text())["box"]["ade_px_top1"] > 0


@pytest.mark.parametrize("row", ["rnn_a", "ego/rnn_a", "const_vel"])
def test_training_with_dropout_masks_for_a_row_without_mc_dropout_is_refused(tmp_path, row):
    """``sampler.masks`` had been accepted and recorded in the run's config, changing nothing
    (``eval masks=`` was already refused on such a row)."""
    cfg = compose_config(f"experiment={row}", *SMOKE, "sampler.masks=2")
    with pytest.raises(ConfigError, match=r"sampler\.masks: 2 for a row without MC dropout"):
        run(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()
    check_config(compose_config("experiment=rnn_ep", *SMOKE, "sampler.masks=2"))  # its ego's


@pytest.mark.parametrize(
    ("settings", "refused"),
    [
        (["data.split.seed=1"], "the test split holds 2 video(s) the model was trained or"),
        (["data.split.held_out=left"], "the test split holds 1 video(s) the model was trained"),
        (["split=train", "data.split.seed=1"], None),  # asked for: its training videos
        (["data.synthetic.seed=3"], None),  # another world: other videos, whatever their names
    ],
)
def test_eval_never_scores_the_videos_a_model_trained_on_as_its_test(
    tmp_path, capsys, settings, refused
):
    """``eval data.split.seed=1`` (or another held-out manoeuvre, another KITTI fold) had
    re-dealt the model's own videos and scored it on a test split holding its training videos,
    without a word."""
    run(compose_config("experiment=ego/const_vel", *SMOKE), tmp_path / "run")
    content = read_checkpoint(tmp_path / "run" / "checkpoints" / "final.ckpt")
    assert set(content["hyper_parameters"]["meta"]["splits"]) == {"train", "val", "test"}
    content["hyper_parameters"]["meta"].pop("splits")  # as a checkpoint of an older version
    torch.save(content, tmp_path / "older.ckpt")
    for number, ckpt in enumerate((tmp_path / "run", tmp_path / "older.ckpt")):
        out = tmp_path / f"ev{number}"
        code = cli(["eval", f"ckpt={ckpt}", *settings, f"hydra.run.dir={out}"])
        err = capsys.readouterr().err
        if refused:
            assert code == 1 and refused in err and "split=train to score" in err, err[-500:]
            assert not out.exists()
        else:
            assert code == 0 and (out / "metrics.json").is_file(), err[-500:]


@pytest.mark.parametrize(
    ("split", "says"),
    [
        ("val", "split=val: the videos the model was chosen (best checkpoint) and calibrated on"),
        ("train", "split=train: the videos the model was trained on"),
        ("test", None),
    ],
)
def test_eval_of_the_models_own_validation_or_training_videos_says_it_is_no_test(
    trained, tmp_path, split, says
):
    """``split=val`` scored the videos the best checkpoint was chosen and the temperature fitted
    on, and reported their coverage as if it were a test's, without a word."""
    assert cli(["eval", f"ckpt={trained}", f"split={split}", f"hydra.run.dir={tmp_path}/ev"]) == 0
    logged = (tmp_path / "ev" / "app.log").read_text()
    assert ("its scores are optimistic and its coverage in-sample" in logged) == (says is not None)
    assert says is None or says in logged


@pytest.fixture(scope="module")
def ridge(tmp_path_factory):
    """A finished smoke run of the box ridge row: a model fitted, not trained."""
    out = tmp_path_factory.mktemp("ridge") / "run"
    run(compose_config("experiment=ridge", *SMOKE), out, experiment="ridge")
    return out


@pytest.mark.parametrize("row", ["ridge", "rnn_p_imu"])
def test_eval_on_other_data_scores_the_checkpoints_own_model(
    trained, ridge, tmp_path, monkeypatch, row
):
    """Before: eval fitted the task to the data it scored (a loaded task was not marked as
    fitted): ``eval data=kitti`` of a synthetic ridge row scored a new ridge fitted on KITTI's
    training split, and a net ran with its normalisation fitted on the new boxes."""
    from nemo_lab.lit.box_task import BoxTask
    from nemo_lab.lit.ego_task import EgoTask

    folder = ridge if row == "ridge" else trained

    def refit(self, train, val):
        raise AssertionError("a loaded checkpoint fitted again")

    monkeypatch.setattr(BoxTask, "fit_data", refit)
    monkeypatch.setattr(EgoTask, "fit_data", refit)
    for world in ("data.synthetic.seed=3", "data.synthetic.seed=0"):  # another world, its own
        out = tmp_path / world[-1]
        assert cli(["eval", f"ckpt={folder}", world, f"hydra.run.dir={out}"]) == 0
    own = json.loads((folder / "metrics.json").read_text())
    scored = json.loads((tmp_path / "0" / "metrics.json").read_text())
    assert scored["box"]["ade_px_top1"] == own["box"]["ade_px_top1"]
    assert scored["box"]["nll"] == own["box"]["nll"]
    if row == "rnn_p_imu":  # its ego stream's spread: calibrated on its own data, not the scored
        other = json.loads((tmp_path / "3" / "metrics.json").read_text())
        assert other["ego"]["temperature"] == scored["ego"]["temperature"]
        assert scored["ego"]["temperature"] == own["ego"]["temperature"]


@pytest.mark.parametrize("row", ["ridge", "rnn_p_imu"])
def test_eval_of_every_video_of_data_the_model_never_saw(trained, ridge, tmp_path, capsys, row):
    """``data.split.test_all``: every video tests (two here: a split by fractions needs three
    and scores a sixth of them); the model's own data so dealt is refused, as is training."""
    folder = ridge if row == "ridge" else trained
    world = ["data.synthetic.seed=3", "data.synthetic.videos=2", "data.split.test_all=true"]
    out = tmp_path / "all"
    assert cli(["eval", f"ckpt={folder}", *world, f"hydra.run.dir={out}"]) == 0
    payload = json.loads((out / "metrics.json").read_text())
    assert payload["data"]["splits"] == {
        "train": [],
        "val": [],
        "test": sorted(payload["box"]["per_video"]),
    }
    assert len(payload["box"]["per_video"]) == 2
    assert ("ego" in payload) == (row == "rnn_p_imu")  # calibrated on its own data's val
    capsys.readouterr()
    own = cli(["eval", f"ckpt={folder}", "data.split.test_all=true", f"hydra.run.dir={out}2"])
    assert own == 1 and "the model was trained or validated on" in capsys.readouterr().err
    split = cli(["eval", f"ckpt={folder}", *world, "split=val", f"hydra.run.dir={out}3"])
    assert split == 1 and "split: val with data.split.test_all" in capsys.readouterr().err


def test_eval_of_a_checkpoint_whose_data_moved_names_the_folder_and_the_way_out(
    trained, tmp_path, capsys
):
    content = read_checkpoint(trained / "checkpoints" / "final.ckpt")
    content["hyper_parameters"]["meta"]["data"]["root"] = str(tmp_path / "gone")
    moved = tmp_path / "moved.ckpt"
    torch.save(content, moved)
    assert cli(["eval", f"ckpt={moved}", f"hydra.run.dir={tmp_path / 'ev'}"]) == 1
    err = capsys.readouterr().err
    assert f"moved.ckpt: data.root: {tmp_path / 'gone'}: recorded there, no such folder" in err
    assert "data.root=DIR where that data is now" in err and not (tmp_path / "ev").exists()


def test_resume_loads_with_weights_only(trained, monkeypatch, tmp_path):
    """The resume path too: Lightning is asked for weights_only loading."""
    import lightning as L

    seen = {}
    real = L.Trainer.fit

    def spy(self, *args, **kwargs):
        seen["weights_only"] = kwargs.get("weights_only")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(L.Trainer, "fit", spy)
    cfg = compose_config("experiment=rnn_p_imu", *SMOKE, "ckpt_path=last")
    resumed = tmp_path / "resumed"
    shutil.copytree(trained, resumed)
    record = json.loads((resumed / "run.json").read_text())
    record["stages"] = {}  # no stage finished yet: each resumes through Lightning
    (resumed / "run.json").write_text(json.dumps(record))
    run(cfg, as_if_killed(resumed))
    assert seen["weights_only"] is True


# ---- 6. run folders that lie -----------------------------------------------------------------


def _snapshot(folder: Path) -> dict[str, bytes]:
    files = (p for p in sorted(folder.rglob("*")) if p.is_file() and p.name != ".lock")
    return {str(p.relative_to(folder)): p.read_bytes() for p in files}


@pytest.mark.parametrize(
    "change", [("seed=1",), ("experiment=rnn_ap",), ("box.epochs=2",), ("data.box_stride=1",)]
)
def test_resume_with_another_config_is_refused_before_writing(trained, change):
    before = _snapshot(trained)
    experiment = "rnn_ap" if "experiment=rnn_ap" in change else "rnn_p_imu"
    overrides = [c for c in change if not c.startswith("experiment")]
    cfg = compose_config(f"experiment={experiment}", *SMOKE, *overrides, "ckpt_path=last")
    with pytest.raises(DataError, match="resume with another config"):
        run(cfg, trained)
    assert _snapshot(trained) == before


@pytest.mark.parametrize(
    ("damage", "field"),
    [
        # a finished stage's kept checkpoint outside its own folder: another run's weights
        (lambda r, other: r["stages"]["ego"].update(checkpoint=str(other)), "stages.ego"),
        (lambda r, _: r["stages"]["ego"].update(checkpoint="checkpoints/joint/x.ckpt"), "stages"),
        (lambda r, _: r["stages"]["ego"].update(checkpoint="../run/x.ckpt"), "stages.ego"),
        (lambda r, _: r["stages"].update(joint="done"), "stages.joint"),  # before: a TypeError
        (lambda r, _: r.update(attempts={"0": {}}), "attempts"),
    ],
)
def test_a_run_record_that_names_what_is_not_its_own_is_refused_on_resume(
    trained, tmp_path, damage, field
):
    """Before: a resume loaded the checkpoint a run.json named for a finished stage wherever it
    lay, and a record of the wrong shape was a traceback."""
    folder = tmp_path / "run"
    shutil.copytree(trained, folder)
    record = json.loads((as_if_killed(folder) / "run.json").read_text())
    damage(record, trained / "checkpoints" / "joint" / "last.ckpt")
    (folder / "run.json").write_text(json.dumps(record))
    before = _snapshot(folder)
    cfg = compose_config("experiment=rnn_p_imu", *SMOKE, "ckpt_path=last")
    with pytest.raises(DataError, match=rf"run\.json: {field}"):
        run(cfg, folder)
    assert _snapshot(folder) == before


def test_a_second_run_into_a_used_folder_is_refused(trained):
    before = _snapshot(trained)
    for experiment in ("rnn_p_imu", "const_vel"):
        with pytest.raises(DataError, match="already holds the run of rnn_p_imu seed 0"):
            run(compose_config(f"experiment={experiment}", *SMOKE), trained)
    assert _snapshot(trained) == before


def test_a_folder_owned_by_a_running_process_is_refused(tmp_path):
    owner = RunFolder(tmp_path / "busy")
    owner.lock()
    code = (
        "from nemo_lab.core.runfolder import RunFolder\n"
        f"RunFolder({str(tmp_path / 'busy')!r}).lock()\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    owner.release()
    assert proc.returncode != 0 and f"in use by pid {os.getpid()}" in proc.stderr


def test_resume_keeps_every_attempts_csv_and_refuses_an_empty_folder(tmp_path):
    out = tmp_path / "run"
    cfg = compose_config("experiment=ego/rnn", *SMOKE)
    run(cfg, out)
    first = (out / "csv" / "ego" / "attempt_1" / "metrics.csv").read_text()
    finished = json.loads((out / "metrics.json").read_text())
    assert run(compose_config("experiment=ego/rnn", *SMOKE, "ckpt_path=last"), out) == finished
    run(compose_config("experiment=ego/rnn", *SMOKE, "ckpt_path=last"), as_if_killed(out))
    assert (out / "csv" / "ego" / "attempt_1" / "metrics.csv").read_text() == first
    assert (out / "csv" / "test_ego" / "attempt_2" / "metrics.csv").is_file()
    record = json.loads((out / "run.json").read_text())
    assert [a["resume"] for a in record["attempts"]] == [False, True]
    assert "finished" in record["attempts"][-1] and "ego" in record["stages"]
    with pytest.raises(DataError, match="holds no run to resume"):
        run(compose_config("experiment=ego/rnn", *SMOKE, "ckpt_path=last"), tmp_path / "new")


def test_a_resume_under_changed_code_is_logged_and_metrics_name_every_code(tmp_path, caplog):
    """A resume (``ckpt_path=last``) after the package's source changed had given one
    metrics.json, as if one code had run: the stages finished before are the old code's."""
    out = tmp_path / "run"
    first = run(compose_config("experiment=const_vel", *SMOKE), out)
    assert first["code"] == [source_digest()]
    record = json.loads((as_if_killed(out) / "run.json").read_text())
    record["attempts"][0]["code"] = "0123456789abcdef"  # as an earlier code would have left it
    (out / "run.json").write_text(json.dumps(record))
    with caplog.at_level("WARNING"):
        resumed = run(compose_config("experiment=const_vel", *SMOKE, "ckpt_path=last"), out)
    assert "resumed under other code" in caplog.text and "0123456789abcdef" in caplog.text
    assert resumed["code"] == ["0123456789abcdef", source_digest()]
    report([str(out)], 2, str(tmp_path / "report"), allow_debug=True)
    said = (tmp_path / "report" / "results.md").read_text()
    assert "1 of 1 runs resumed under changed code" in said and str(out) in said


def test_a_checkpoint_file_resumes_only_its_own_stage(trained, tmp_path):
    joint = next((trained / "checkpoints" / "joint").glob("best-*.ckpt"))
    payload = run(
        compose_config("experiment=rnn_p_imu", *SMOKE, f"ckpt_path={joint}"), tmp_path / "a"
    )
    assert payload["best_val"]["stage"] == "joint"
    assert not (tmp_path / "a" / "checkpoints" / "ego").exists()  # the ego stage was skipped
    ego = next((trained / "checkpoints" / "ego").glob("best-*.ckpt"))
    with pytest.raises(ConfigError, match="checkpoint of the 'ego' stage; this row's stages"):
        run(compose_config("experiment=rnn_np", *SMOKE, f"ckpt_path={ego}"), tmp_path / "b")


# ---- 7. values that mean "forever" (and other nonsense), refused at start-up -----------------


@pytest.mark.parametrize(
    "override",
    [
        "trainer.max_epochs=-1",
        "trainer.max_epochs=0",
        "ego.epochs=0",
        "box.epochs=-3",
        "trainer.max_steps=0",
        "data.batch_size=0",
        "k=0",
        "trainer.limit_train_batches=0",
        "trainer.check_val_every_n_epoch=0",
        "box.batch_size=0",
        "ego.validate_every=-1",
        "box.patience=0",
        "ego.net.dropout=1.0",
        "ego.optimizer.lr=-0.1",
        "data.t_obs=1",
        "seed=-1",
        "threads=4096",  # more threads than CPUs only wait for each other
        "data.eval_rollouts=0",
        "data.eval_rollouts=19",  # fewer than one agent's 20 modes of the min-error curve
        "box.net.nll_beta=-1",
        "data.synthetic.min_frames=0",
        "data.synthetic.render_scale=0",
        "data.synthetic.flow=bogus",
        # a negative noise failed deep in numpy; a negative speed or spike rate generated a world
        "data.synthetic.imu_speed_noise_mps=-1",
        "data.synthetic.max_speed_mps=-1",
        "data.synthetic.orb_spike_probability=2",
        "data.synthetic.camera.focal_px=0",
        "data.synthetic.seed=-4",
        "sampler.teacher=[2.0,-1.0]",
        # quoted numbers (text) had ended in a TypeError traceback where they were compared
        "ego.optimizer.lr='0.001'",
        "box.net.dropout='0.2'",
        "box.net.nll_beta='0.5'",
        "data.split.test_all=true",  # eval's: nothing would train or validate
    ],
)
def test_unbounded_or_meaningless_values_are_refused_naming_the_key(override, tmp_path):
    cfg = compose_config("experiment=rnn_ae", *SMOKE, override)
    key = override.split("=")[0]
    with pytest.raises(ConfigError, match=f"config: {key.replace('.', r'.')}:"):
        run(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    ("override", "key"),
    [
        # a task's own arguments went unchecked until its checkpoint was read back (eval)
        ("box.task.ego_weight=-1", "box.task.ego_weight"),  # the ego stream trained uphill
        ("box.task.box_weight=0", "box.task.box_weight"),  # the box stage trained nothing
        ("box.task.prior_schedule=[2,0]", "box.task.prior_schedule"),  # a probability of 2
        ("ego.task.teacher_schedule=[1.5,0]", "ego.task.teacher_schedule"),
        # torch refused them at the first training step, with a traceback
        ("+ego.optimizer.weight_decay=-1", "ego.optimizer"),
        ("+box.optimizer.momentum=-1", "box.optimizer"),
        ("box.lr_schedule.factor=3", "box.lr_schedule"),  # the lr tripled every 3 epochs
        ("ego.lr_schedule.every_epochs=nan", "ego.lr_schedule"),  # every lr nan: diverged
        ("ego.lr_schedule.every_epochs=2.5", "ego.lr_schedule"),
        ("trainer.gradient_clip_val=-1", "trainer.gradient_clip_val"),  # reversed every step
        # Hydra's own flags: a TypeError traceback from instantiate
        ("ego.optimizer._partial_=0", "ego.optimizer._partial_"),
        ("+box.lr_schedule._convert_=yes", "box.lr_schedule._convert_"),
        ("kalman ego.task=0", "ego.task"),  # a row without an ego stream: a TypeError before
        # a Trainer argument every stage sets: a TypeError after the data (two values for one),
        ("+trainer.default_root_dir=/elsewhere", "trainer.default_root_dir"),
        ("+trainer.logger=false", "trainer.logger"),
        ("+trainer.callbacks=[]", "trainer.callbacks"),
        ("+trainer.val_check_interval=2", "trainer.val_check_interval"),  # validation mid-epoch
        # a net's setting another key decides: a shape error after the data, or replaced
        ("ego.net.t_pred=30", "ego.net.t_pred"),
        ("box.net.ego_dim=3", "box.net.ego_dim"),
        ("+box.net.image_size=[100,100]", "box.net.image_size"),
        ("paths.output_dir=/elsewhere", "paths.output_dir"),  # the run went to its own folder
        ("+trainer.min_epochs=3", "trainer.min_epochs"),  # a smoke stage's 1 epoch had won
    ],
)
def test_training_settings_are_checked_before_any_data(override, key, tmp_path):
    row, _, override = override.rpartition(" ")  # "ROW override", or the override alone
    cfg = compose_config(f"experiment={row or 'rnn_ae'}", *SMOKE, override)
    with pytest.raises(ConfigError, match=f"config: {key.replace('.', r'.')}:"):
        check_config(cfg)
    with pytest.raises(ConfigError, match=f"config: {key.replace('.', r'.')}:"):
        run(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    ("overrides", "says"),
    [
        # the world was generated and trained on, DIR never read
        ("data.root=DIR", "data.root: set, but data=synthetic does not read it"),
        ("data=kitti data.bad_tracks=drop", "data.bad_tracks: set, but data=kitti does not"),
        ("data=folder data.root=DIR data.kitti.classes=[Car]", "data.kitti.classes: set"),
        ("data=hevi data.root=DIR data.synthetic.videos=5", "data.synthetic.videos: set"),
        # folds (KITTI's default) split the videos: the fractions, seed and held-out unread
        ("data=kitti data.split.held_out=left", "data.split.held_out: set, but data.folds"),
        ("data=kitti data.split.val_fraction=0.3", "data.split.val_fraction: set"),
        ("data.sequences={train:[0],val:[1],test:[2]} data.split.seed=2", "data.split.seed: set"),
    ],
)
def test_a_data_setting_nothing_reads_is_refused_not_ignored(overrides, says, tmp_path, capsys):
    args = overrides.replace("DIR", str(tmp_path)).split()
    out = tmp_path / "run"
    assert cli(["train", "experiment=rnn_ae", *SMOKE, *args, f"hydra.run.dir={out}"]) == 1
    assert f"config: {says}" in capsys.readouterr().err
    assert not out.exists()


def test_a_setting_a_profile_gives_every_source_is_no_refusal():
    """The smoke profile sizes the synthetic world whatever the data: not the user's doing;
    only a ``data.synthetic.*`` the command line gives is refused off the world."""
    args = ["experiment=rnn_ae", *SMOKE, "data=kitti"]
    cfg = compose_config(*args)
    check_config(cfg)
    check_given_read(cfg.data, given_data_keys(args))
    with pytest.raises(ConfigError, match=r"data\.synthetic\.videos: set, but data=kitti"):
        check_given_read(cfg.data, given_data_keys([*args, "data.synthetic.videos=12"]))


def test_a_data_setting_nothing_reads_is_refused_by_value_wherever_a_run_starts(tmp_path):
    cfg = compose_config("experiment=rnn_ae", *SMOKE, f"data.root={tmp_path}")
    with pytest.raises(ConfigError, match=r"data\.root: set, but data=synthetic"):
        run(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    "override",
    [
        "callbacks.early_stopping.patience=-1",  # Lightning would stop at the first validation
        "callbacks.early_stopping.patience=0",
        "callbacks.early_stopping.mode=max",  # would stop on an improving ADE
        "callbacks.model_checkpoint.mode=max",  # would keep the worst checkpoint
        # the stage restored the last weights, or a killed run had no last.ckpt to resume from
        "callbacks.model_checkpoint.save_top_k=0",
        "callbacks.model_checkpoint.save_last=false",
        "+callbacks.model_checkpoint.every_n_epochs=2",  # a validated epoch no candidate
        "+callbacks.model_checkpoint.every_n_train_steps=5",
        # what each stage supplies had replaced the given value without a word
        "+callbacks.model_checkpoint.dirpath=/elsewhere",
        "+callbacks.early_stopping.monitor=val/loss",
        "+logger.csv.version=3",
    ],
)
def test_what_a_stage_needs_of_its_callbacks_and_loggers_is_checked_at_start(override, tmp_path):
    cfg = compose_config("experiment=rnn_ae", *SMOKE, "callbacks=early_stopping", override)
    key = override.split("=")[0]
    with pytest.raises(ConfigError, match=f"config: {key.replace('.', r'.')}:"):
        run(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_an_ego_prior_from_a_stream_with_no_forecast_of_its_own_is_refused(tmp_path):
    cfg = compose_config("experiment=rnn_p_imu", *SMOKE, "ego=const_vel")
    with pytest.raises(ConfigError, match=r"box\.prior: ego, but the ego stream is const_vel"):
        run(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_a_streams_patience_without_early_stopping_is_refused(tmp_path):
    """``ego.patience`` is early stopping's: without that callback it would mean nothing."""
    cfg = compose_config("experiment=rnn_ae", *SMOKE, "ego.patience=5")
    with pytest.raises(ConfigError, match=r"config: ego\.patience: set without an early-stop"):
        run(cfg, tmp_path / "run")
    cfg = compose_config("experiment=rnn_ae", *SMOKE, "ego.patience=5", "callbacks=early_stopping")
    check_config(cfg)


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        (("box.epochs=5", "box.validate_every=2"), "box.validate_every"),
        (("ego.epochs=4", "trainer.check_val_every_n_epoch=3"), "trainer.check_val_every_n_epoch"),
        (("trainer.max_epochs=3", "box.validate_every=2"), "box.validate_every"),
    ],
)
def test_a_validation_interval_that_skips_the_last_epoch_is_refused(overrides, key, tmp_path):
    cfg = compose_config("experiment=rnn_ae", *SMOKE, *overrides)
    with pytest.raises(ConfigError, match=f"config: {key.replace('.', r'.')}: .* epochs"):
        run(cfg, tmp_path / "run")


def test_a_misspelled_argument_in_an_experiment_file_is_caught_before_data(tmp_path):
    cfg = compose_config("experiment=rnn_ae", *SMOKE, "+ego.net.hiden_dim=8")
    with pytest.raises(ConfigError, match=r"ego\.net\.hiden_dim: not a parameter of"):
        run(cfg, tmp_path / "run")


@pytest.mark.parametrize(
    ("override", "error", "says"),
    [
        ("box.net.wta_relax=2", ConfigError, r"box\.net\.wta_relax: 2"),  # the net's own check
        ("data.synthetic.agents_per_video=0", DataError, "no box window"),  # an empty road
        # what the run supplies a task, given too: the given value had been dropped unsaid
        ("+ego.task.k=7", ConfigError, r"ego\.task\.k: given, but the run supplies it"),
        ("+box.task.k=7", ConfigError, r"box\.task\.k: given, but the run supplies it"),
    ],
)
def test_a_problem_found_reading_the_data_or_building_a_task_ends_the_run_before_any_stage(
    override, error, says, tmp_path
):
    """The box stream's (the first two) had ended the run only once the ego stage had trained
    and kept its checkpoint; a task argument given twice had been dropped without a word."""
    with pytest.raises(error, match=says):
        run(compose_config("experiment=rnn_ae", *SMOKE, override), tmp_path / "run")
    assert not list((tmp_path / "run").rglob("*.ckpt"))


# ---- user errors are one line, exit 1, and leave no empty run folder --------------------------


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (("experiment=rnn_np", "data=folder", "data.root=/no/such/dataset"), "no such folder"),
        (("experiment=rnn_np", "trainer.max_epochs=-1"), "trainer.max_epochs: -1"),
        (("experiment=rnn_np", "data=kitti", "data.root=/no/kitti"), "no such folder"),
        (("experiment=rnn_np", "data.split.val_fraction=0.9"), "leaving no training video"),
    ],
)
def test_cli_user_errors_are_one_line_and_leave_no_run_folder(tmp_path, args, says):
    out = tmp_path / "run"
    proc = run_nemo_lab(*args, "debug=smoke", f"hydra.run.dir={out}")
    assert proc.returncode == 1
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and says in errors[0], proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    assert not out.exists()


@pytest.mark.parametrize(
    "overrides", [("experiment=rnn_ae_ridge",), ("experiment=rnn_ae", "profile=kitti")]
)
def test_a_world_where_nothing_moves_is_forecast_as_still(tmp_path, overrides):
    """Every speed, yaw rate, box and flow constant over the training split: the ridge ego
    row's spread of 0 made the joint loss NaN at its first step; reading such a feature at
    unit scale but forecasting it at that scale too let an untrained offset through (hundreds
    of px). A constant is read unscaled and forecast as the constant."""
    from dataclasses import replace

    import numpy as np

    from nemo_lab.data.sources.store import write_dataset
    from nemo_lab.data.synthetic.config import WorldConfig
    from nemo_lab.data.synthetic.generate import generate_world

    still = []
    for rec in generate_world(WorldConfig(videos=8, min_frames=50, max_frames=60, seed=1)):
        imu = np.stack([np.full(len(rec.frame_ids), 8.0), np.zeros(len(rec.frame_ids))], 1)
        tracks = tuple(
            replace(t, boxes=np.repeat(t.boxes[:1], len(t), 0), flow=np.zeros_like(t.flow))
            for t in rec.tracks
        )
        still.append(replace(rec, ego_imu=imu, ego_orb=np.zeros_like(rec.ego_orb), tracks=tracks))
    root = write_dataset(tmp_path / "still", still)
    run(compose_config(*overrides, "data=folder", f"data.root={root}", *SMOKE), tmp_path / "run")
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["box"]["ade_px_top1"] < 0.1 and metrics["ego"]["ade_m_top1"] < 0.01
